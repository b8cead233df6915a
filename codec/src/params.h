// Parameter parsing shared by the codec factories (private to codec/). Every codec
// reads its CodecParams through a ParamReader so that an unknown name or a bad
// value is reported the same way everywhere, naming the codec, the parameter and
// what would have been accepted (STYLE.md, "Unknown config keys ... are reported
// by name, with the accepted values").
#pragma once

#include <charconv>
#include <cstdint>
#include <initializer_list>
#include <sstream>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>

namespace volstream::codec::detail {

/// Validates and reads one codec's parameters. Construction rejects any name not
/// in `accepted`; each accessor parses one value with a range check. Throws
/// CodecError(Errc::kBadParameter) with a message such as
///   "zstd: unknown parameter 'lvl' (accepted: level, shuffle)"
///   "zstd: level must be an integer in 1..19, got '25'".
/// Not thread-safe; a factory uses one reader for one call.
class ParamReader {
 public:
  ParamReader(std::string_view codecId, const CodecParams& params,
              std::initializer_list<std::string_view> accepted)
      : codecId_(codecId), params_(params), accepted_(accepted) {
    for (const auto& [name, value] : params_) {
      bool known = false;
      for (std::string_view a : accepted_) known = known || a == name;
      if (!known) {
        std::string list;
        for (std::string_view a : accepted_) {
          if (!list.empty()) list += ", ";
          list += a;
        }
        if (list.empty()) list = "none";
        fail("unknown parameter '" + name + "' (accepted: " + list + ")");
      }
    }
  }

  /// The integer parameter `name` in [lo, hi], or `fallback` when absent. Accepts
  /// only a complete decimal integer ("+5", " 5", "5x" and "5.0" are rejected).
  std::int64_t integer(std::string_view name, std::int64_t lo, std::int64_t hi,
                       std::int64_t fallback) const {
    const std::string* text = find(name);
    if (!text) return fallback;
    std::int64_t v = 0;
    const char* first = text->data();
    const char* last = first + text->size();
    const auto [ptr, ec] = std::from_chars(first, last, v);
    if (text->empty() || ec != std::errc() || ptr != last || v < lo || v > hi)
      fail(std::string(name) + " must be an integer in " + std::to_string(lo) + ".." +
           std::to_string(hi) + ", got '" + *text + "'");
    return v;
  }

  /// The real parameter `name` in [lo, hi], or `fallback` when absent. NaN is
  /// never accepted; infinities only if the range contains them.
  double real(std::string_view name, double lo, double hi, double fallback) const {
    const std::string* text = find(name);
    if (!text) return fallback;
    double v = 0;
    const char* first = text->data();
    const char* last = first + text->size();
    const auto [ptr, ec] = std::from_chars(first, last, v);
    if (text->empty() || ec != std::errc() || ptr != last || !(v >= lo && v <= hi)) {
      std::ostringstream range;
      range << lo << ".." << hi;
      fail(std::string(name) + " must be a number in " + range.str() + ", got '" + *text + "'");
    }
    return v;
  }

 private:
  const std::string* find(std::string_view name) const {
    const auto it = params_.find(name);
    return it == params_.end() ? nullptr : &it->second;
  }

  [[noreturn]] void fail(const std::string& what) const {
    throw CodecError(Errc::kBadParameter, std::string(codecId_) + ": " + what);
  }

  std::string_view codecId_;
  const CodecParams& params_;
  std::vector<std::string_view> accepted_;
};

}  // namespace volstream::codec::detail
