// A small streaming CSV reader for numeric logs: RFC 4180 quoting, std::from_chars
// numbers, and a file:line:column in every error message.
#pragma once

#include <cstdint>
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

/// Longest line a log may have (bytes, without its line ending): a line longer than this
/// is an error, so that a damaged file (or /dev/zero) cannot exhaust memory.
inline constexpr std::size_t max_line_bytes = std::size_t{1} << 20;

/// The name messages give a path: "<stdin>" for "-".
std::string display_name(const std::string& path);

/// The delimiter of a line, as CsvReader detects it from a log's first line: ',' when the
/// line has a comma outside quotes, else a tab, else ';', else ' ' when spaces separate
/// two fields; ',' when the line is one field (comma is the default when nothing decides).
char detect_delimiter(std::string_view line);

/// How messages name a delimiter: "','", "tab", "';'", "space".
std::string delimiter_name(char delimiter);

/// Reads a CSV file whose first non-blank line is a header of column names (or, headerless,
/// the first record). Fields are separated by the delimiter of that line (detect_delimiter:
/// comma, tab, semicolon, or runs of spaces, which count as one); a line that uses another
/// of them is an error ("mixed delimiters"). A field may be quoted ("a,b", "" for a quote);
/// spaces around a field are ignored; CRLF and a UTF-8 byte-order mark are accepted;
/// blank lines are skipped. Quoted fields may not span lines (a log never needs it).
/// The file is read front to back once: a pipe, a FIFO or standard input ("-") will do.
/// Every problem in the text throws InputError with "FILE:LINE:COL: what 'text'"; a read
/// error throws SystemError with the file and the line reached.
class CsvReader {
 public:
  /// Opens the file ("-": standard input) and reads the header. Throws InputError when
  /// the file cannot be opened, is a directory, is empty, has no header (first line all
  /// numbers) or a header that is not valid UTF-8.
  /// `headerless`: the file has no header (a positional column map); the first non-blank
  /// line is the first record, and header() names the fields by position "1", "2", ...
  /// Throws InputError when that line is all words (it looks like a header).
  explicit CsvReader(std::string path, bool headerless = false);
  /// A reader of lines read elsewhere (a live stream) that opens nothing: `first` is the
  /// first non-blank line, line `line` of the stream `name`, taken as the constructor above
  /// takes a file's (the header, or headerless the first record's fields), and the records
  /// are handed in by parse(), the first record of a headerless stream too.
  CsvReader(std::string name, std::string_view first, std::size_t line, bool headerless);
  CsvReader(const CsvReader&) = delete;
  CsvReader& operator=(const CsvReader&) = delete;

  /// The path as messages give it ("<stdin>" for "-").
  const std::string& path() const { return name_; }
  const std::vector<std::string>& header() const { return header_; }
  /// 1-based character column where header field i starts (line header_line()).
  std::size_t header_column(std::size_t i) const { return header_cols_[i]; }
  std::size_t header_line() const { return header_line_; }
  /// True when the file was opened headerless: header_line() is then the first record's.
  bool headerless() const { return headerless_; }
  /// The fields' delimiter: ',', '\t', ';' or ' ' (runs of spaces).
  char delimiter() const { return delim_; }

  /// Reads the next record. False at end of file (always for a reader of lines read
  /// elsewhere). Throws InputError when the record's field count differs from the header's.
  bool next();
  /// Makes `text`, line `line`, the current record, split as next() splits a record of the
  /// file; throws InputError as next() does.
  void parse(std::string_view text, std::size_t line);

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

  /// Bytes consumed so far and the file's size (for a progress bar; 0 when the input is
  /// not a regular file).
  std::uint64_t bytes_read() const { return bytes_read_; }
  std::uint64_t file_size() const { return file_size_; }

  /// "FILE:LINE:COL: " for field i of the current record.
  std::string where(std::size_t i) const;
  /// "FILE:LINE: " for the current record.
  std::string where() const;

 private:
  bool read_line();        // next physical line into line_buf_ (false at EOF)
  void take_first_line();  // line_buf_ (line physical_line_) as the header or first record
  void take_record();      // line_buf_ (line physical_line_) as the current record
  bool fill();  // more bytes into buf_ (false at EOF); throws SystemError on a read error
  void split(std::string_view s, std::size_t line, std::vector<std::string>& out,
             std::vector<std::size_t>& cols) const;
  // Throws "mixed delimiters" when an unquoted field of line `s` holds another delimiter
  // (with `spaces`, also a space inside a field). Only on error paths and the first line.
  void check_mixed(std::string_view s, std::size_t line, const std::vector<std::string>& fields,
                   const std::vector<std::size_t>& cols, bool spaces) const;

  std::string path_;
  std::string name_;  // path_ as messages give it
  struct Fd {         // closed however the constructor ends
    int fd = -1;
    bool own = false;
    Fd() = default;
    Fd(const Fd&) = delete;
    Fd& operator=(const Fd&) = delete;
    ~Fd();
  } fd_;
  std::vector<char> buf_;
  std::size_t buf_pos_ = 0, buf_len_ = 0;
  bool eof_ = false;
  std::uint64_t file_size_ = 0;
  std::uint64_t bytes_read_ = 0;
  std::string line_buf_;
  std::size_t physical_line_ = 0;

  std::vector<std::string> header_;
  std::vector<std::size_t> header_cols_;
  std::size_t header_line_ = 0;
  bool headerless_ = false;
  char delim_ = ',';
  bool pending_ = false;  // headerless: the first record is read and not yet handed out

  std::string text_;
  std::vector<std::string> fields_;
  std::vector<std::size_t> cols_;
  std::size_t line_ = 0;
};

/// Why parse_double() failed.
enum class NumberError : std::uint8_t { none, malformed, out_of_range };

/// Parses a whole string_view as a double with std::from_chars (one leading '+' is
/// accepted; "+-5" is not a number). Returns false when any character is left over
/// (`why` = malformed) or the number is beyond double's range, such as 1e400 or 1e-400
/// (`why` = out_of_range).
bool parse_double(std::string_view s, double& out, NumberError* why = nullptr);

/// True when s is valid UTF-8; otherwise `bad` is the byte offset of the first bad byte.
bool valid_utf8(std::string_view s, std::size_t& bad);

}  // namespace magarray::tool
