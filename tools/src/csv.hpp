// A small streaming CSV reader for numeric logs: RFC 4180 quoting, std::from_chars
// numbers, and a file:line:column in every error message.
#pragma once

#include <cstdint>
#include <fstream>
#include <string>
#include <string_view>
#include <vector>

namespace magarray::tool {

/// A parsed numeric cell: a finite number, an empty cell, or NaN/Inf.
struct Cell {
  enum Kind : std::uint8_t { number, empty, non_finite };
  Kind kind = empty;
  double value = 0.0;
  bool finite() const { return kind == number; }
};

/// Reads a CSV file whose first non-blank line is a header of column names.
/// Fields are separated by ','; a field may be quoted ("a,b", "" for a quote);
/// spaces around a field are ignored; CRLF and a UTF-8 byte-order mark are accepted;
/// blank lines are skipped. Quoted fields may not span lines (a log never needs it).
/// Every problem throws InputError with "FILE:LINE:COL: what 'text'".
class CsvReader {
 public:
  /// Opens the file and reads the header. Throws InputError when the file
  /// cannot be opened, is empty, has no header (first line all numbers) or a
  /// header that is not valid UTF-8.
  explicit CsvReader(std::string path);

  const std::string& path() const { return path_; }
  const std::vector<std::string>& header() const { return header_; }
  /// 1-based character column where header field i starts (line header_line()).
  std::size_t header_column(std::size_t i) const { return header_cols_[i]; }
  std::size_t header_line() const { return header_line_; }

  /// Reads the next record. False at end of file. Throws InputError when the
  /// record's field count differs from the header's.
  bool next();

  /// 1-based line number of the current record.
  std::size_t line() const { return line_; }
  /// The current record's text, without its line ending.
  std::string_view text() const { return text_; }
  std::size_t size() const { return fields_.size(); }
  /// Field i of the current record (unquoted, trimmed).
  std::string_view field(std::size_t i) const { return fields_[i]; }
  /// 1-based character column where field i starts.
  std::size_t column(std::size_t i) const { return cols_[i]; }

  /// Field i as a number. "nan", "inf", "-inf", "infinity" (any case) give
  /// Cell::non_finite, an empty field Cell::empty. Anything else that is not
  /// entirely a decimal number throws InputError naming the column.
  Cell number(std::size_t i) const;

  /// Bytes consumed so far and the file's size (for a progress bar).
  std::uint64_t bytes_read() const { return bytes_read_; }
  std::uint64_t file_size() const { return file_size_; }

  /// "FILE:LINE:COL: " for field i of the current record.
  std::string where(std::size_t i) const;
  /// "FILE:LINE: " for the current record.
  std::string where() const;

 private:
  bool read_line();  // next physical line into line_buf_ (false at EOF)
  void split(std::string_view s, std::size_t line, std::vector<std::string>& out,
             std::vector<std::size_t>& cols) const;

  std::string path_;
  std::ifstream in_;
  std::uint64_t file_size_ = 0;
  std::uint64_t bytes_read_ = 0;
  std::string line_buf_;
  std::size_t physical_line_ = 0;

  std::vector<std::string> header_;
  std::vector<std::size_t> header_cols_;
  std::size_t header_line_ = 0;

  std::string text_;
  std::vector<std::string> fields_;
  std::vector<std::size_t> cols_;
  std::size_t line_ = 0;
};

/// Parses a whole string_view as a double with std::from_chars (a leading '+'
/// is accepted). Returns false when any character is left over.
bool parse_double(std::string_view s, double& out);

/// True when s is valid UTF-8; otherwise `bad` is the byte offset of the first bad byte.
bool valid_utf8(std::string_view s, std::size_t& bad);

}  // namespace magarray::tool
