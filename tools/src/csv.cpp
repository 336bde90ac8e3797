// The streaming CSV reader (see csv.hpp).
#include "csv.hpp"

#include "errors.hpp"

#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <system_error>

namespace magarray::tool {

std::string quote(const std::string& text, std::size_t max_len) {
  std::string out = "'";
  std::size_t n = 0;
  for (unsigned char c : text) {
    if (n++ >= max_len) {
      out += "...";
      break;
    }
    if (c < 0x20 || c >= 0x7f || c == '\'') {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\x%02x", c);
      out += buf;
    } else {
      out += static_cast<char>(c);
    }
  }
  return out + "'";
}

bool parse_double(std::string_view s, double& out) {
  if (s.empty()) return false;
  const char* first = s.data();
  const char* last = s.data() + s.size();
  if (*first == '+') ++first;
  if (first == last) return false;
  const auto r = std::from_chars(first, last, out, std::chars_format::general);
  return r.ec == std::errc() && r.ptr == last;
}

bool valid_utf8(std::string_view s, std::size_t& bad) {
  std::size_t i = 0;
  while (i < s.size()) {
    const auto c = static_cast<unsigned char>(s[i]);
    std::size_t len = 0;
    std::uint32_t cp = 0;
    if (c < 0x80) {
      ++i;
      continue;
    }
    if ((c & 0xE0) == 0xC0) {
      len = 2;
      cp = c & 0x1Fu;
    } else if ((c & 0xF0) == 0xE0) {
      len = 3;
      cp = c & 0x0Fu;
    } else if ((c & 0xF8) == 0xF0) {
      len = 4;
      cp = c & 0x07u;
    } else {
      bad = i;
      return false;
    }
    if (i + len > s.size()) {
      bad = i;
      return false;
    }
    for (std::size_t k = 1; k < len; ++k) {
      const auto d = static_cast<unsigned char>(s[i + k]);
      if ((d & 0xC0) != 0x80) {
        bad = i;
        return false;
      }
      cp = (cp << 6) | (d & 0x3Fu);
    }
    // Overlong forms, surrogates and values past U+10FFFF are not UTF-8.
    if ((len == 2 && cp < 0x80) || (len == 3 && cp < 0x800) || (len == 4 && cp < 0x10000) ||
        cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) {
      bad = i;
      return false;
    }
    i += len;
  }
  return true;
}

namespace {

bool blank(std::string_view s) {
  for (char c : s)
    if (c != ' ' && c != '\t') return false;
  return true;
}

bool is_non_finite_word(std::string_view s) {
  if (!s.empty() && (s[0] == '-' || s[0] == '+')) s.remove_prefix(1);
  std::string w(s);
  for (auto& c : w) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return w == "nan" || w == "inf" || w == "infinity";
}

}  // namespace

CsvReader::CsvReader(std::string path) : path_(std::move(path)) {
  in_.open(path_, std::ios::binary);
  if (!in_) throw InputError(path_ + ": cannot open file for reading");
  in_.seekg(0, std::ios::end);
  file_size_ = static_cast<std::uint64_t>(in_.tellg());
  in_.seekg(0, std::ios::beg);

  // The header is the first non-blank line.
  bool got = false;
  while (read_line()) {
    if (physical_line_ == 1 && line_buf_.compare(0, 3, "\xEF\xBB\xBF") == 0) line_buf_.erase(0, 3);
    if (!blank(line_buf_)) {
      got = true;
      break;
    }
  }
  if (!got)
    throw InputError(path_ +
                     ": empty file: no header and no data (expected a header such as mx,my,mz)");
  header_line_ = physical_line_;
  std::size_t bad = 0;
  if (!valid_utf8(line_buf_, bad)) {
    const std::size_t from = bad >= 8 ? bad - 8 : 0;
    throw InputError(path_ + ":" + std::to_string(header_line_) + ":" + std::to_string(bad + 1) +
                     ": header is not valid UTF-8 at " +
                     quote(line_buf_.substr(from, bad - from + 8)));
  }
  split(line_buf_, header_line_, header_, header_cols_);
  bool all_numbers = true;
  for (const auto& h : header_) {
    double v;
    if (!(parse_double(h, v) || is_non_finite_word(h))) all_numbers = false;
  }
  if (all_numbers)
    throw InputError(path_ + ":" + std::to_string(header_line_) +
                     ":1: missing header: the first line " + quote(line_buf_) +
                     " holds numbers; it must name the columns (e.g. mx,my,mz)");
  for (std::size_t i = 0; i < header_.size(); ++i)
    if (header_[i].empty())
      throw InputError(path_ + ":" + std::to_string(header_line_) + ":" +
                       std::to_string(header_cols_[i]) + ": empty column name in header " +
                       quote(line_buf_));
}

bool CsvReader::read_line() {
  if (!std::getline(in_, line_buf_)) return false;
  ++physical_line_;
  bytes_read_ += line_buf_.size() + 1;
  if (!line_buf_.empty() && line_buf_.back() == '\r') line_buf_.pop_back();
  return true;
}

void CsvReader::split(std::string_view s, std::size_t line, std::vector<std::string>& out,
                      std::vector<std::size_t>& cols) const {
  out.clear();
  cols.clear();
  std::size_t i = 0;
  const std::size_t n = s.size();
  while (true) {
    while (i < n && (s[i] == ' ' || s[i] == '\t')) ++i;
    std::string field;
    cols.push_back(i + 1);
    if (i < n && s[i] == '"') {
      const std::size_t open = i;
      ++i;
      bool closed = false;
      while (i < n) {
        if (s[i] == '"') {
          if (i + 1 < n && s[i + 1] == '"') {
            field += '"';
            i += 2;
          } else {
            ++i;
            closed = true;
            break;
          }
        } else {
          field += s[i++];
        }
      }
      if (!closed)
        throw InputError(path_ + ":" + std::to_string(line) + ":" + std::to_string(open + 1) +
                         ": unterminated quoted field " + quote(std::string(s.substr(open))));
      while (i < n && (s[i] == ' ' || s[i] == '\t')) ++i;
      if (i < n && s[i] != ',')
        throw InputError(path_ + ":" + std::to_string(line) + ":" + std::to_string(i + 1) +
                         ": text after a closing quote " + quote(std::string(s.substr(open))));
    } else {
      const std::size_t start = i;
      while (i < n && s[i] != ',') ++i;
      std::size_t end = i;
      while (end > start && (s[end - 1] == ' ' || s[end - 1] == '\t')) --end;
      field.assign(s.substr(start, end - start));
    }
    out.push_back(std::move(field));
    if (i >= n) break;
    ++i;  // the comma
  }
}

bool CsvReader::next() {
  while (read_line()) {
    if (blank(line_buf_)) continue;
    line_ = physical_line_;
    text_ = line_buf_;
    split(text_, line_, fields_, cols_);
    if (fields_.size() != header_.size()) {
      const std::size_t col =
          fields_.size() > header_.size() ? cols_[header_.size()] : text_.size() + 1;
      throw InputError(path_ + ":" + std::to_string(line_) + ":" + std::to_string(col) +
                       ": wrong column count: " + std::to_string(fields_.size()) +
                       " fields where the header has " + std::to_string(header_.size()) + " in " +
                       quote(text_, 60));
    }
    return true;
  }
  return false;
}

std::string CsvReader::where() const { return path_ + ":" + std::to_string(line_) + ": "; }

std::string CsvReader::where(std::size_t i) const {
  return path_ + ":" + std::to_string(line_) + ":" + std::to_string(cols_[i]) + ": ";
}

Cell CsvReader::number(std::size_t i) const {
  const std::string& s = fields_[i];
  Cell c;
  if (s.empty()) return c;
  if (parse_double(s, c.value)) {
    c.kind = std::isfinite(c.value) ? Cell::number : Cell::non_finite;
    return c;
  }
  if (is_non_finite_word(s)) {
    c.kind = Cell::non_finite;
    return c;
  }
  throw InputError(where(i) + "malformed number " + quote(s) + " in column " + quote(header_[i]));
}

}  // namespace magarray::tool
