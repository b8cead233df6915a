// Errc spellings (PROTOCOL.md "Error codes") and the std::error_category.
#include <array>
#include <string>
#include <string_view>

#include <volstream/protocol/messages.h>

namespace volstream::protocol {
namespace {

struct ErrcEntry {
  Errc code;
  std::string_view wire;
  std::string_view description;
};

// Indexed by value - 1; values are never renumbered.
constexpr std::array<ErrcEntry, 18> kErrcs{{
    {Errc::kBadJson, "bad_json", "not a JSON object, or not parseable"},
    {Errc::kBadUtf8, "bad_utf8", "text message is not valid UTF-8"},
    {Errc::kNotText, "not_text", "binary message from the client"},
    {Errc::kTooLarge, "too_large", "text message over the size limit"},
    {Errc::kUnknownType, "unknown_type", "message type missing or unknown"},
    {Errc::kMissingField, "missing_field", "a required field is absent"},
    {Errc::kBadField, "bad_field", "a field of the wrong type, out of range, or unknown"},
    {Errc::kUnsupportedVersion, "unsupported_version", "no protocol version in common"},
    {Errc::kUnauthorized, "unauthorized", "missing or wrong token"},
    {Errc::kNotReady, "not_ready", "message not valid in the session's state"},
    {Errc::kBadState, "bad_state", "second hello"},
    {Errc::kUnknownDataset, "unknown_dataset", "dataset not served"},
    {Errc::kBadName, "bad_name", "invalid dataset name"},
    {Errc::kBadCamera, "bad_camera", "degenerate camera"},
    {Errc::kBadTf, "bad_tf", "invalid transfer function"},
    {Errc::kUnknownPreset, "unknown_preset", "unknown transfer-function preset"},
    {Errc::kInternal, "internal", "server failed to render"},
    {Errc::kBadFrame, "bad_frame", "malformed binary frame"},
}};

const ErrcEntry* find(int value) {
  if (value < 1 || value > int(kErrcs.size())) return nullptr;
  return &kErrcs[std::size_t(value - 1)];
}

class ProtocolCategory final : public std::error_category {
 public:
  const char* name() const noexcept override { return "volstream.protocol"; }
  std::string message(int value) const override {
    const ErrcEntry* e = find(value);
    return e ? std::string(e->description) : "unknown volstream.protocol error";
  }
};

}  // namespace

std::string_view toString(Errc code) {
  const ErrcEntry* e = find(int(code));
  return e ? e->wire : std::string_view("unknown");
}

std::optional<Errc> parseErrc(std::string_view code) {
  for (const ErrcEntry& e : kErrcs) {
    if (e.wire == code) return e.code;
  }
  return std::nullopt;
}

const std::error_category& errorCategory() noexcept {
  static const ProtocolCategory category;
  return category;
}

}  // namespace volstream::protocol
