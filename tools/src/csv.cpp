// The streaming CSV reader (see csv.hpp).
#include "csv.hpp"

#include "errors.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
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

std::string display_name(const std::string& path) { return path == "-" ? "<stdin>" : path; }

bool parse_double(std::string_view s, double& out, NumberError* why) {
  if (why) *why = NumberError::malformed;
  if (s.empty()) return false;
  const char* first = s.data();
  const char* last = s.data() + s.size();
  if (*first == '+') {
    ++first;
    // from_chars takes a '-' of its own: "+-5" would read as -5.
    if (first == last || *first == '-' || *first == '+') return false;
  }
  double v = 0;
  const auto r = std::from_chars(first, last, v, std::chars_format::general);
  if (r.ptr != last) return false;
  if (r.ec == std::errc::result_out_of_range) {
    if (why) *why = NumberError::out_of_range;
    return false;
  }
  if (r.ec != std::errc()) return false;
  out = v;
  if (why) *why = NumberError::none;
  return true;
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

char detect_delimiter(std::string_view line) {
  bool comma = false, tab = false, semicolon = false, space = false, quoted = false;
  for (std::size_t i = 0; i < line.size(); ++i) {
    const char c = line[i];
    if (c == '"') quoted = !quoted;  // a doubled quote toggles twice
    if (quoted) continue;
    if (c == ',') comma = true;
    if (c == '\t') tab = true;
    if (c == ';') semicolon = true;
    // A space between two fields, not padding at either end of the line.
    if (c == ' ' && i > 0 && line[i - 1] != ' ' && line[i - 1] != '\t') {
      const std::size_t next = line.find_first_not_of(" \t", i);
      if (next != std::string_view::npos) space = true;
    }
  }
  return comma ? ',' : tab ? '\t' : semicolon ? ';' : space ? ' ' : ',';
}

std::string delimiter_name(char delimiter) {
  switch (delimiter) {
    case '\t': return "tab";
    case ' ': return "space";
    default: return std::string("'") + delimiter + "'";
  }
}

CsvReader::CsvReader(std::string path, bool headerless)
    : path_(std::move(path)), name_(display_name(path_)), headerless_(headerless) {
  if (path_ == "-") {
    fd_.fd = STDIN_FILENO;
  } else {
    fd_.fd = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_.fd < 0)
      throw InputError(name_ + ": cannot open file for reading: " + std::strerror(errno));
    fd_.own = true;
  }
  struct stat st {};
  if (::fstat(fd_.fd, &st) == 0) {
    if (S_ISDIR(st.st_mode)) throw InputError(name_ + ": is a directory (expected a CSV log)");
    if (S_ISREG(st.st_mode)) file_size_ = static_cast<std::uint64_t>(st.st_size);
  }
  buf_.resize(std::size_t{1} << 16);

  // The header (headerless: the first record) is the first non-blank line.
  bool got = false;
  while (read_line()) {
    if (physical_line_ == 1 && line_buf_.compare(0, 3, "\xEF\xBB\xBF") == 0) line_buf_.erase(0, 3);
    if (!blank(line_buf_)) {
      got = true;
      break;
    }
  }
  if (!got)
    throw InputError(name_ + (headerless_ ? ": empty file: no data"
                                          : ": empty file: no header and no data (expected a "
                                            "header such as mx,my,mz)"));
  take_first_line();
}

CsvReader::CsvReader(std::string name, std::string_view first, std::size_t line, bool headerless)
    : path_(name), name_(std::move(name)), headerless_(headerless) {
  line_buf_.assign(first);
  physical_line_ = line;
  take_first_line();
  pending_ = false;  // parse() hands every record in, the first one too
}

void CsvReader::take_first_line() {
  header_line_ = physical_line_;
  const std::string at = name_ + ":" + std::to_string(header_line_) + ":";
  delim_ = detect_delimiter(line_buf_);
  if (headerless_) {
    line_ = header_line_;
    text_.swap(line_buf_);
    split(text_, line_, fields_, cols_);
    check_mixed(text_, line_, fields_, cols_, delim_ != ' ');
    bool any_number = false;
    for (const auto& f : fields_) {
      double v;
      if (f.empty() || parse_double(f, v) || is_non_finite_word(f)) any_number = true;
    }
    if (!any_number)
      throw InputError(at + "1: the first line " + quote(text_, 60) +
                       " looks like a header, but a positional --columns map means the file "
                       "has none: map the columns by name instead (e.g. --columns mx=MagX,...)");
    header_cols_ = cols_;
    for (std::size_t i = 0; i < fields_.size(); ++i) header_.push_back(std::to_string(i + 1));
    pending_ = true;
    return;
  }
  std::size_t bad = 0;
  if (!valid_utf8(line_buf_, bad)) {
    const std::size_t from = bad >= 8 ? bad - 8 : 0;
    throw InputError(at + std::to_string(bad + 1) + ": header is not valid UTF-8 at " +
                     quote(line_buf_.substr(from, bad - from + 8)));
  }
  split(line_buf_, header_line_, header_, header_cols_);
  check_mixed(line_buf_, header_line_, header_, header_cols_, false);
  bool all_numbers = true;
  for (const auto& h : header_) {
    double v;
    if (!(parse_double(h, v) || is_non_finite_word(h))) all_numbers = false;
  }
  if (all_numbers)
    throw InputError(at + "1: missing header: the first line " + quote(line_buf_) +
                     " holds numbers; it must name the columns (e.g. mx,my,mz), or give their "
                     "positions with --columns (e.g. --columns 1,2,3)");
  for (std::size_t i = 0; i < header_.size(); ++i)
    if (header_[i].empty())
      throw InputError(at + std::to_string(header_cols_[i]) + ": empty column name in header " +
                       quote(line_buf_));
}

void CsvReader::check_mixed(std::string_view s, std::size_t line,
                            const std::vector<std::string>& fields,
                            const std::vector<std::size_t>& cols, bool spaces) const {
  for (std::size_t i = 0; i < fields.size(); ++i) {
    const std::size_t start = cols[i] - 1;
    if (start < s.size() && s[start] == '"') continue;  // quoted: any text is data
    const std::string& f = fields[i];
    for (std::size_t k = 0; k < f.size(); ++k) {
      const char c = f[k];
      const bool other = c != delim_ && (c == ',' || c == ';' || c == '\t' || (spaces && c == ' '));
      if (!other) continue;
      const bool first = line == header_line_;
      throw InputError(name_ + ":" + std::to_string(line) + ":" + std::to_string(cols[i] + k) +
                       ": mixed delimiters: " + delimiter_name(c) +
                       " in a line of fields split by " + delimiter_name(delim_) +
                       (first ? " (the first line's delimiter)"
                              : " (the delimiter of line " + std::to_string(header_line_) + ")") +
                       ": " + quote(std::string(s), 60));
    }
  }
}

CsvReader::Fd::~Fd() {
  if (own && fd >= 0) ::close(fd);
}

bool CsvReader::fill() {
  if (eof_) return false;
  while (true) {
    const ssize_t n = ::read(fd_.fd, buf_.data(), buf_.size());
    if (n > 0) {
      buf_pos_ = 0;
      buf_len_ = static_cast<std::size_t>(n);
      return true;
    }
    if (n == 0) {
      eof_ = true;
      return false;
    }
    if (errno == EINTR) continue;
    const int e = errno;
    throw SystemError(name_ + ": read error after line " + std::to_string(physical_line_) + ": " +
                      std::strerror(e) + " (nothing was written)");
  }
}

bool CsvReader::read_line() {
  line_buf_.clear();
  bool any = false;
  while (true) {
    if (buf_pos_ == buf_len_ && !fill()) break;
    any = true;
    const char* begin = buf_.data() + buf_pos_;
    const std::size_t avail = buf_len_ - buf_pos_;
    const void* nl = std::memchr(begin, '\n', avail);
    const std::size_t take =
        nl ? static_cast<std::size_t>(static_cast<const char*>(nl) - begin) : avail;
    if (line_buf_.size() + take > max_line_bytes)
      throw InputError(name_ + ":" + std::to_string(physical_line_ + 1) + ":1: line longer than " +
                       std::to_string(max_line_bytes >> 20) +
                       " MiB (not a text log, or a damaged one)");
    line_buf_.append(begin, take);
    buf_pos_ += take;
    bytes_read_ += take;
    if (nl) {
      ++buf_pos_;
      ++bytes_read_;
      break;
    }
  }
  if (!any) return false;
  ++physical_line_;
  if (!line_buf_.empty() && line_buf_.back() == '\r') line_buf_.pop_back();
  return true;
}

void CsvReader::split(std::string_view s, std::size_t line, std::vector<std::string>& out,
                      std::vector<std::size_t>& cols) const {
  // The strings of `out` are reused from record to record: a log has the same fields on
  // every line, so after the first record no field allocates.
  std::size_t k = 0;
  cols.clear();
  std::size_t i = 0;
  const std::size_t n = s.size();
  // Spaces and tabs around a field are padding, except the delimiter itself (two tabs in a
  // row delimit an empty field).
  const char tab = delim_ == '\t' ? ' ' : '\t';
  while (true) {
    while (i < n && (s[i] == ' ' || s[i] == tab)) ++i;
    if (k == out.size()) out.emplace_back();
    std::string& field = out[k++];
    field.clear();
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
        throw InputError(name_ + ":" + std::to_string(line) + ":" + std::to_string(open + 1) +
                         ": unterminated quoted field " + quote(std::string(s.substr(open))));
      const std::size_t after = i;
      while (i < n && (s[i] == ' ' || s[i] == tab)) ++i;
      if (i < n && s[i] != delim_ && !(delim_ == ' ' && i > after))
        throw InputError(name_ + ":" + std::to_string(line) + ":" + std::to_string(i + 1) +
                         ": text after a closing quote " + quote(std::string(s.substr(open))));
    } else {
      const std::size_t start = i;
      const void* d = std::memchr(s.data() + i, delim_, n - i);
      i = d ? static_cast<std::size_t>(static_cast<const char*>(d) - s.data()) : n;
      std::size_t end = i;
      while (end > start && (s[end - 1] == ' ' || s[end - 1] == tab)) --end;
      field.assign(s.data() + start, end - start);
    }
    if (delim_ == ' ') {
      // A run of spaces is one delimiter, and spaces that end the line delimit nothing.
      while (i < n && (s[i] == ' ' || s[i] == tab)) ++i;
      if (i >= n) break;
      continue;
    }
    if (i >= n) break;
    ++i;  // the delimiter
  }
  out.resize(k);
}

bool CsvReader::next() {
  if (pending_) {
    pending_ = false;
    return true;
  }
  if (fd_.fd < 0) return false;  // parse() hands the records in
  while (read_line()) {
    if (blank(line_buf_)) continue;
    take_record();
    return true;
  }
  return false;
}

void CsvReader::parse(std::string_view text, std::size_t line) {
  line_buf_.assign(text);
  physical_line_ = line;
  take_record();
}

void CsvReader::take_record() {
  line_ = physical_line_;
  text_.swap(line_buf_);  // no copy: read_line() refills line_buf_
  split(text_, line_, fields_, cols_);
  if (fields_.size() != header_.size()) {
    // Another delimiter is named only when the line reads as split by it: a space in a
    // text cell of a comma log is not why its count is wrong.
    if (const char d = detect_delimiter(text_); d != delim_)
      check_mixed(text_, line_, fields_, cols_, d == ' ');
    const std::size_t col =
        fields_.size() > header_.size() ? cols_[header_.size()] : text_.size() + 1;
    throw InputError(name_ + ":" + std::to_string(line_) + ":" + std::to_string(col) +
                     ": wrong column count: " + std::to_string(fields_.size()) +
                     " fields where the header has " + std::to_string(header_.size()) + " in " +
                     quote(text_, 60));
  }
}

std::string CsvReader::where() const { return name_ + ":" + std::to_string(line_) + ": "; }

std::string CsvReader::where(std::size_t i) const {
  return name_ + ":" + std::to_string(line_) + ":" + std::to_string(cols_[i]) + ": ";
}

Cell CsvReader::number(std::size_t i) const {
  const std::string& s = fields_[i];
  Cell c;
  if (s.empty()) return c;
  NumberError why = NumberError::none;
  if (parse_double(s, c.value, &why)) {
    c.kind = std::isfinite(c.value) ? Cell::number : Cell::non_finite;
    return c;
  }
  if (is_non_finite_word(s)) {
    c.kind = Cell::non_finite;
    return c;
  }
  if (delim_ == ';' && s.find(',') != std::string::npos && text_[cols_[i] - 1] != '"')
    throw InputError(where(i) + "malformed number " + quote(s) + " in column " + quote(header_[i]) +
                     ": decimal commas are not read (write 1.5, not 1,5)");
  check_mixed(text_, line_, fields_, cols_, false);
  if (why == NumberError::out_of_range)
    throw InputError(where(i) + "number out of range " + quote(s) + " in column " +
                     quote(header_[i]) + " (beyond double precision's range)");
  throw InputError(where(i) + "malformed number " + quote(s) + " in column " + quote(header_[i]));
}

}  // namespace magarray::tool
