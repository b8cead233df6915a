// Private: strict JSON parsing (duplicate keys, depth, overflow reported by
// name) and field readers that throw ProtocolError naming the field, the value
// and the accepted range. Every ProtocolError thrown carries the message's id.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <optional>
#include <string>
#include <string_view>

#include <volstream/protocol/messages.h>
#include <nlohmann/json.hpp>

namespace volstream::protocol::detail {

using Json = nlohmann::json;
using OrderedJson = nlohmann::ordered_json;

/// Containers nested deeper than this are bad_json (no message needs more
/// than 4; the limit keeps hostile input from costing stack or time).
inline constexpr std::size_t kMaxJsonDepth = 32;
/// A string field without its own length limit (server messages).
inline constexpr std::size_t kAnyLength = static_cast<std::size_t>(-1);

/// Parses `text` (already size- and UTF-8-checked) as one JSON value: RFC 8259
/// plus no duplicate keys in an object and nesting <= kMaxJsonDepth.
/// Throws bad_json, or bad_field for a number too large for binary64.
Json parseJson(std::string_view text);

/// A value for an error message: compact JSON, ASCII only, at most ~40 chars.
std::string describe(const Json& value);
/// A double as the shortest text that reads back as it ("0.05", "1e+30", "inf").
std::string formatNumber(double value);
/// `s` as a quoted, escaped, ASCII-only JSON string, truncated.
std::string quote(std::string_view s);

/// The id read from a message and what it is (for error messages).
struct Context {
  std::optional<std::uint32_t> id;
  std::string what;  ///< "camera", "tf.points[2]", ...
  [[noreturn]] void fail(Errc code, const std::string& message) const;
};

/// Reads the fields of one JSON object. `path` prefixes field names in
/// messages ("" at the top level, "points[2]." inside a TF point).
class ObjectReader {
 public:
  ObjectReader(const Json& object, const Context& context, std::string path = {})
      : object_(object), context_(context), path_(std::move(path)) {}

  /// bad_field naming the first field (in key order) not in `accepted`.
  void rejectUnknown(std::initializer_list<std::string_view> accepted) const;

  const Json* find(std::string_view name) const;
  const Json& require(std::string_view name) const;  ///< missing_field
  std::string name(std::string_view field) const { return path_ + std::string(field); }
  [[noreturn]] void badField(std::string_view field, const Json& value,
                             std::string_view expected) const;
  const Context& context() const { return context_; }

  // Typed readers; the optional ones return nullopt when the field is absent.
  double number(std::string_view field, const Json& value) const;  ///< finite
  double numberIn(std::string_view field, double lo, double hi, bool loOpen = false,
                  bool hiOpen = false) const;  ///< required
  std::optional<double> optNumberIn(std::string_view field, double lo, double hi,
                                    bool loOpen = false, bool hiOpen = false) const;
  /// An integer literal (no fraction or exponent) in [lo, hi].
  std::int64_t integer(std::string_view field, const Json& value, std::int64_t lo,
                       std::int64_t hi) const;
  std::optional<std::int64_t> optInteger(std::string_view field, std::int64_t lo,
                                         std::int64_t hi) const;
  std::uint64_t unsignedInteger(std::string_view field, const Json& value) const;
  std::uint64_t requireUnsigned(std::string_view field) const;
  std::optional<bool> optBool(std::string_view field) const;
  std::string string(std::string_view field, const Json& value, std::size_t maxBytes) const;
  std::optional<std::string> optString(std::string_view field, std::size_t maxBytes) const;
  std::string requireString(std::string_view field, std::size_t maxBytes) const;

 private:
  const Json& object_;
  const Context& context_;
  std::string path_;
};

/// Parses the JSON and checks the top level is an object; size and UTF-8 first.
Json parseTopLevelObject(std::string_view text, std::size_t maxBytes);

}  // namespace volstream::protocol::detail
