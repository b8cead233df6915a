#include "json_support.h"

#include <charconv>
#include <cmath>
#include <cstdio>
#include <limits>
#include <utility>
#include <vector>

#include "utf8.h"

namespace volstream::protocol::detail {
namespace {

constexpr std::size_t kMaxDescribed = 40;

std::string truncated(std::string s, std::size_t max) {
  if (s.size() > max) {
    s.resize(max);
    s += "...";
  }
  return s;
}

// A DOM builder for nlohmann's SAX parser that is stricter than the built-in
// one: a duplicate key is an error (RFC 8259 leaves it open; taking the last
// silently would let two parsers disagree about a message), nesting is
// bounded, and a number that overflows binary64 (1e999) is reported as a bad
// field by its path instead of a generic parse error.
class StrictDomBuilder final : public nlohmann::json_sax<Json> {
 public:
  Json root;

  bool null() override { return put(nullptr); }
  bool boolean(bool v) override { return put(v); }
  bool number_integer(number_integer_t v) override { return put(v); }
  bool number_unsigned(number_unsigned_t v) override { return put(v); }
  bool number_float(number_float_t v, const string_t&) override { return put(v); }
  bool string(string_t& v) override { return put(std::move(v)); }
  bool binary(binary_t& v) override { return put(Json::binary(std::move(v))); }
  bool start_object(std::size_t) override { return push(Json::object()); }
  bool start_array(std::size_t) override { return push(Json::array()); }
  bool end_object() override { return pop(); }
  bool end_array() override { return pop(); }

  bool key(string_t& k) override {
    Level& top = stack_.back();
    auto [it, inserted] = top.container->get_ref<Json::object_t&>().emplace(k, nullptr);
    if (!inserted) {
      throw ProtocolError(Errc::kBadJson, "duplicate key " + quote(k) + " in " + where());
    }
    top.key = std::move(k);
    slot_ = &it->second;
    return true;
  }

  bool parse_error(std::size_t position, const std::string& /*lastToken*/,
                   const nlohmann::detail::exception& ex) override {
    if (ex.id == 406) {  // out_of_range.406: number overflow
      throw ProtocolError(Errc::kBadField,
                          "field " + quote(path()) + " must be a finite number, got a number " +
                              "too large for binary64 at byte " + std::to_string(position));
    }
    // nlohmann's text is one line ("[json.exception.parse_error.101] parse
    // error at line 1, column 3: syntax error ..."); drop the bracketed id.
    std::string text = ex.what();
    if (auto close = text.find("] "); close != std::string::npos) text.erase(0, close + 2);
    throw ProtocolError(Errc::kBadJson, "not parseable JSON: " + truncated(text, 200));
  }

 private:
  struct Level {
    Json* container;
    std::string key;  ///< the object's current key
  };

  bool put(Json&& value) {
    place(std::move(value));
    return true;
  }

  Json* place(Json&& value) {
    if (stack_.empty()) {
      root = std::move(value);
      return &root;
    }
    Json& container = *stack_.back().container;
    if (container.is_array()) {
      auto& array = container.get_ref<Json::array_t&>();
      array.push_back(std::move(value));
      return &array.back();
    }
    *slot_ = std::move(value);
    return slot_;
  }

  bool push(Json&& container) {
    if (stack_.size() >= kMaxJsonDepth) {
      throw ProtocolError(Errc::kBadJson,
                          "JSON nested deeper than " + std::to_string(kMaxJsonDepth) + " levels");
    }
    // Pointers stay valid: a container's address changes only when its parent
    // array grows, and a parent never grows while a child is open.
    Json* at = place(std::move(container));
    stack_.push_back({at, {}});
    return true;
  }

  bool pop() {
    stack_.pop_back();
    return true;
  }

  // "eye[1]", "points[2].x": where the value being parsed goes.
  std::string path() const {
    std::string out;
    for (const Level& level : stack_) {
      if (level.container->is_array()) {
        out += "[" + std::to_string(level.container->size()) + "]";
      } else {
        if (!out.empty()) out += '.';
        out += level.key;
      }
    }
    return out;
  }

  std::string where() const {
    const std::string p = path();
    return p.empty() ? std::string("the top-level object") : "object " + quote(p);
  }

  std::vector<Level> stack_;
  Json* slot_ = nullptr;
};

std::string interval(double lo, double hi, bool loOpen, bool hiOpen) {
  if (std::isinf(hi)) return (loOpen ? "> " : ">= ") + formatNumber(lo);
  return std::string(loOpen ? "in (" : "in [") + formatNumber(lo) + ", " + formatNumber(hi) +
         (hiOpen ? ")" : "]");
}

}  // namespace

Json parseJson(std::string_view text) {
  StrictDomBuilder builder;
  Json::sax_parse(text.begin(), text.end(), &builder, nlohmann::json::input_format_t::json,
                  /*strict=*/true, /*ignore_comments=*/false);
  return std::move(builder.root);
}

Json parseTopLevelObject(std::string_view text, std::size_t maxBytes) {
  if (text.size() > maxBytes) {
    throw ProtocolError(Errc::kTooLarge, "message of " + std::to_string(text.size()) +
                                             " bytes is over the limit of " +
                                             std::to_string(maxBytes) + " bytes");
  }
  if (const std::size_t bad = firstInvalidUtf8(text); bad != kUtf8Valid) {
    char hex[8];
    std::snprintf(hex, sizeof hex, "0x%02X", unsigned(static_cast<unsigned char>(text[bad])));
    throw ProtocolError(Errc::kBadUtf8,
                        "invalid UTF-8 at byte " + std::to_string(bad) + " (" + hex + ")");
  }
  Json doc = parseJson(text);
  if (!doc.is_object()) {
    throw ProtocolError(Errc::kBadJson,
                        std::string("the message must be a JSON object, got ") + doc.type_name());
  }
  return doc;
}

std::string formatNumber(double value) {
  if (std::isnan(value)) return "nan";
  if (std::isinf(value)) return value < 0 ? "-inf" : "inf";
  char buf[32];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, value);
  return ec == std::errc() ? std::string(buf, end) : std::string("?");
}

std::string describe(const Json& value) {
  if (value.is_number_float()) return formatNumber(value.get<double>());
  return truncated(value.dump(-1, ' ', /*ensure_ascii=*/true, Json::error_handler_t::replace),
                   kMaxDescribed);
}

std::string quote(std::string_view s) {
  return truncated(
      Json(std::string(s)).dump(-1, ' ', /*ensure_ascii=*/true, Json::error_handler_t::replace),
      kMaxDescribed + 8);
}

void Context::fail(Errc code, const std::string& message) const {
  throw ProtocolError(code, what.empty() ? message : what + ": " + message, id);
}

void ObjectReader::rejectUnknown(std::initializer_list<std::string_view> accepted) const {
  for (const auto& [key, value] : object_.items()) {
    bool known = false;
    for (std::string_view a : accepted) known = known || a == key;
    if (known) continue;
    std::string list;
    for (std::string_view a : accepted) {
      if (a == "type" || a == "id") continue;
      list += list.empty() ? "" : ", ";
      list += a;
    }
    context_.fail(Errc::kBadField, "unknown field " + quote(path_ + key) + " (accepted: " +
                                       (list.empty() ? std::string("none") : list) + ")");
  }
}

const Json* ObjectReader::find(std::string_view name) const {
  auto it = object_.find(name);
  return it == object_.end() ? nullptr : &*it;
}

const Json& ObjectReader::require(std::string_view field) const {
  const Json* v = find(field);
  if (!v) context_.fail(Errc::kMissingField, "missing field " + quote(name(field)));
  return *v;
}

void ObjectReader::badField(std::string_view field, const Json& value,
                            std::string_view expected) const {
  context_.fail(Errc::kBadField, "field " + quote(name(field)) + " must be " +
                                     std::string(expected) + ", got " + describe(value));
}

double ObjectReader::number(std::string_view field, const Json& value) const {
  if (!value.is_number()) badField(field, value, "a finite number");
  const double d = value.get<double>();
  if (!std::isfinite(d)) badField(field, value, "a finite number");
  return d;
}

std::optional<double> ObjectReader::optNumberIn(std::string_view field, double lo, double hi,
                                                bool loOpen, bool hiOpen) const {
  const Json* v = find(field);
  if (!v) return std::nullopt;
  const std::string expected = "a number " + interval(lo, hi, loOpen, hiOpen);
  if (!v->is_number()) badField(field, *v, expected);
  const double d = v->get<double>();
  const bool inside =
      std::isfinite(d) && (loOpen ? d > lo : d >= lo) && (hiOpen ? d < hi : d <= hi);
  if (!inside) badField(field, *v, expected);
  return d;
}

double ObjectReader::numberIn(std::string_view field, double lo, double hi, bool loOpen,
                              bool hiOpen) const {
  require(field);
  return *optNumberIn(field, lo, hi, loOpen, hiOpen);
}

std::int64_t ObjectReader::integer(std::string_view field, const Json& value, std::int64_t lo,
                                   std::int64_t hi) const {
  const std::string expected =
      "an integer in [" + std::to_string(lo) + ", " + std::to_string(hi) + "]";
  std::int64_t i = 0;
  if (value.is_number_unsigned()) {
    const auto u = value.get<std::uint64_t>();
    if (u > std::uint64_t(std::numeric_limits<std::int64_t>::max()))
      badField(field, value, expected);
    i = std::int64_t(u);
  } else if (value.is_number_integer()) {
    i = value.get<std::int64_t>();
  } else {
    badField(field, value, expected);
  }
  if (i < lo || i > hi) badField(field, value, expected);
  return i;
}

std::optional<std::int64_t> ObjectReader::optInteger(std::string_view field, std::int64_t lo,
                                                     std::int64_t hi) const {
  const Json* v = find(field);
  if (!v) return std::nullopt;
  return integer(field, *v, lo, hi);
}

std::uint64_t ObjectReader::unsignedInteger(std::string_view field, const Json& value) const {
  if (value.is_number_unsigned()) return value.get<std::uint64_t>();
  if (value.is_number_integer() && value.get<std::int64_t>() >= 0) {
    return std::uint64_t(value.get<std::int64_t>());
  }
  badField(field, value, "a non-negative integer");
}

std::uint64_t ObjectReader::requireUnsigned(std::string_view field) const {
  return unsignedInteger(field, require(field));
}

std::optional<bool> ObjectReader::optBool(std::string_view field) const {
  const Json* v = find(field);
  if (!v) return std::nullopt;
  if (!v->is_boolean()) badField(field, *v, "true or false");
  return v->get<bool>();
}

std::string ObjectReader::string(std::string_view field, const Json& value,
                                 std::size_t maxBytes) const {
  const std::string expected = maxBytes == kAnyLength
                                   ? std::string("a string")
                                   : "a string of at most " + std::to_string(maxBytes) + " bytes";
  if (!value.is_string()) badField(field, value, expected);
  const auto& s = value.get_ref<const std::string&>();
  if (s.size() > maxBytes) {
    context_.fail(Errc::kBadField, "field " + quote(name(field)) + " must be " + expected +
                                       ", got " + std::to_string(s.size()) + " bytes");
  }
  return s;
}

std::optional<std::string> ObjectReader::optString(std::string_view field,
                                                   std::size_t maxBytes) const {
  const Json* v = find(field);
  if (!v) return std::nullopt;
  return string(field, *v, maxBytes);
}

std::string ObjectReader::requireString(std::string_view field, std::size_t maxBytes) const {
  return string(field, require(field), maxBytes);
}

}  // namespace volstream::protocol::detail
