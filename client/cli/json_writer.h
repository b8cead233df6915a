// A minimal JSON writer for the client's outputs (frames.json, --json): the
// client links only the protocol, fmt and Boost headers, and what it writes
// is flat numbers and strings.
#pragma once

#include <cmath>
#include <cstdint>
#include <string>
#include <string_view>

#include <fmt/format.h>

namespace volstream::client {

class JsonWriter {
 public:
  JsonWriter& beginObject() { return open('{'); }
  JsonWriter& endObject() { return close('}'); }
  JsonWriter& beginArray() { return open('['); }
  JsonWriter& endArray() { return close(']'); }
  JsonWriter& key(std::string_view k) {
    comma();
    string(k);
    out_ += ':';
    afterKey_ = true;
    return *this;
  }
  JsonWriter& value(std::string_view s) { return comma(), string(s), *this; }
  JsonWriter& value(const char* s) { return value(std::string_view(s)); }
  JsonWriter& value(bool b) { return comma(), out_ += b ? "true" : "false", *this; }
  JsonWriter& value(double d) {
    comma();
    // JSON has no NaN/Inf: null, as JavaScript's JSON.stringify writes them.
    out_ += std::isfinite(d) ? fmt::format("{}", d) : "null";
    return *this;
  }
  /// Header fields are binary32: the shortest text that reads back as the float.
  JsonWriter& value(float f) {
    comma();
    out_ += std::isfinite(f) ? fmt::format("{}", f) : "null";
    return *this;
  }
  JsonWriter& value(std::uint64_t u) { return comma(), out_ += fmt::format("{}", u), *this; }
  JsonWriter& value(std::int64_t i) { return comma(), out_ += fmt::format("{}", i), *this; }
  JsonWriter& value(int i) { return value(std::int64_t(i)); }
  JsonWriter& value(unsigned i) { return value(std::uint64_t(i)); }
  template <class T>
  JsonWriter& field(std::string_view k, const T& v) {
    return key(k).value(v);
  }
  const std::string& str() const { return out_; }

 private:
  JsonWriter& open(char c) {
    comma();
    out_ += c;
    first_ = true;
    return *this;
  }
  JsonWriter& close(char c) {
    out_ += c;
    first_ = false;
    return *this;
  }
  void comma() {
    if (afterKey_) {
      afterKey_ = false;
      return;
    }
    if (!first_) out_ += ',';
    first_ = false;
  }
  void string(std::string_view s) {
    out_ += '"';
    for (const char ch : s) {
      const auto c = static_cast<unsigned char>(ch);
      if (c == '"' || c == '\\') {
        out_ += '\\';
        out_ += ch;
      } else if (c < 0x20) {
        out_ += fmt::format("\\u{:04x}", unsigned(c));
      } else {
        out_ += ch;
      }
    }
    out_ += '"';
  }

  std::string out_;
  bool first_ = true;
  bool afterKey_ = false;
};

}  // namespace volstream::client
