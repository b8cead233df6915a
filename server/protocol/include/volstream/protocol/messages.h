// The volstream wire protocol (server/PROTOCOL.md): message types, their JSON
// encoding and decoding with full validation, the binary frame header, and
// the limits every reader enforces. Depends on nothing of render/brickstore;
// shared by the server and volstream-client.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <system_error>
#include <variant>
#include <vector>

namespace volstream::protocol {

/// The protocol version this code speaks (PROTOCOL.md "Changelog").
inline constexpr std::uint32_t kVersion = 1;
/// Bytes of a version-1 frame header.
inline constexpr std::size_t kFrameHeaderBytes = 64;

/// PROTOCOL.md "Limits". The parser enforces them; the server may lower
/// maxImageEdge from its config.
struct Limits {
  std::size_t maxMessageBytes = 64 * 1024;
  int minImageEdge = 16;
  int maxImageEdge = 4096;
  std::size_t maxTfPoints = 1024;
  std::size_t maxTokenBytes = 256;
  std::size_t maxClientNameBytes = 64;
  std::size_t maxDatasetNameBytes = 64;
  /// Cap on a server text message a client parses (PROTOCOL.md "Limits":
  /// `datasets` with many histograms exceeds the client-message limit).
  std::size_t maxServerMessageBytes = 16 * 1024 * 1024;
};

/// PROTOCOL.md "Error codes". Values are never renumbered.
enum class Errc : int {
  kBadJson = 1,
  kBadUtf8 = 2,
  kNotText = 3,
  kTooLarge = 4,
  kUnknownType = 5,
  kMissingField = 6,
  kBadField = 7,
  kUnsupportedVersion = 8,
  kUnauthorized = 9,
  kNotReady = 10,
  kBadState = 11,
  kUnknownDataset = 12,
  kBadName = 13,
  kBadCamera = 14,
  kBadTf = 15,
  kUnknownPreset = 16,
  kInternal = 17,
  kBadFrame = 18,  ///< a binary frame that fails validation (client side)
};

/// The wire spelling: "bad_json", "bad_utf8", ...
std::string_view toString(Errc code);
/// Parses a wire spelling; nullopt for an unknown one.
std::optional<Errc> parseErrc(std::string_view code);
/// The category behind Errc; name() is "volstream.protocol".
const std::error_category& errorCategory() noexcept;
inline std::error_code make_error_code(Errc e) noexcept {
  return {static_cast<int>(e), errorCategory()};
}

/// What a parser throws: the code, one line naming the problem (field, value,
/// limit), and the message's id when it had a readable one.
class ProtocolError : public std::runtime_error {
 public:
  ProtocolError(Errc code, const std::string& message, std::optional<std::uint32_t> id = {})
      : std::runtime_error(message), code_(code), id_(id) {}
  Errc code() const noexcept { return code_; }
  const std::optional<std::uint32_t>& id() const noexcept { return id_; }

 private:
  Errc code_;
  std::optional<std::uint32_t> id_;
};

using Vec3 = std::array<double, 3>;

enum class ViewKind : std::uint8_t { k3d = 0, kAxial = 1, kCoronal = 2, kSagittal = 3 };
inline constexpr int kViewCount = 4;
/// "3d", "axial", "coronal", "sagittal".
std::string_view toString(ViewKind view);
std::optional<ViewKind> parseViewKind(std::string_view s);

/// Whether `name` is a valid dataset name (PROTOCOL.md `bad_name`).
bool isValidDatasetName(std::string_view name, const Limits& limits = {});
/// Whether `text` is well-formed UTF-8 (Unicode 15, table 3-7: no overlong
/// forms, no surrogates, nothing above U+10FFFF).
bool isValidUtf8(std::string_view text) noexcept;

// ---- client -> server ------------------------------------------------------

struct Hello {
  std::vector<std::uint32_t> protocols{kVersion};
  std::string token;   ///< empty: none given
  std::string client;  ///< free text, may be empty
  bool operator==(const Hello&) const = default;
};
struct ListDatasets {
  bool operator==(const ListDatasets&) const = default;
};
struct Open {
  std::string dataset;  ///< validated with isValidDatasetName
  bool operator==(const Open&) const = default;
};
struct CloseDataset {
  bool operator==(const CloseDataset&) const = default;
};
struct CameraMsg {
  ViewKind view = ViewKind::k3d;  ///< only k3d is accepted
  bool orthographic = false;
  Vec3 eye{0, 0, 1}, target{0, 0, 0}, up{0, 0, 1};
  double fovYDeg = 40;
  double orthoHeight = 1;
  bool operator==(const CameraMsg&) const = default;
};
struct TfPointMsg {
  double x = 0;
  std::array<double, 4> rgba{};
  bool operator==(const TfPointMsg&) const = default;
};
struct TfMsg {
  std::string preset;              ///< non-empty: a preset (points empty)
  std::vector<TfPointMsg> points;  ///< else 1..maxTfPoints, sorted by x
  std::optional<std::array<double, 2>> domain;
  int resolution = 256;
  bool operator==(const TfMsg&) const = default;
};
enum class Mode : std::uint8_t { kDvr, kMip, kIso };
std::string_view toString(Mode mode);
struct ModeMsg {
  Mode mode = Mode::kDvr;
  std::optional<double> iso;
  std::optional<bool> shading;
  bool operator==(const ModeMsg&) const = default;
};
/// Every field optional: only the given ones change.
struct QualityMsg {
  std::optional<double> lodTolerance, step, ert;
  std::optional<int> jpegQuality, interactionQuality;
  std::optional<double> interactionScale, interactionLod;
  std::optional<int> stillMs;
  std::optional<bool> lossless;
  std::optional<int> interactionBudgetMs;
  std::optional<int> accumulate;
  std::optional<bool> preintegration;
  bool operator==(const QualityMsg&) const = default;
};
struct ResizeMsg {
  ViewKind view = ViewKind::k3d;
  int width = 512, height = 512;
  bool operator==(const ResizeMsg&) const = default;
};
struct SliceMsg {
  ViewKind view = ViewKind::kAxial;  ///< not k3d
  bool enabled = true;
  double position = 0.5;
  bool operator==(const SliceMsg&) const = default;
};
struct Ack {
  std::uint32_t frame = 0;
  bool operator==(const Ack&) const = default;
};
struct StatsRequest {
  bool operator==(const StatsRequest&) const = default;
};

using ClientBody = std::variant<Hello, ListDatasets, Open, CloseDataset, CameraMsg, TfMsg, ModeMsg,
                                QualityMsg, ResizeMsg, SliceMsg, Ack, StatsRequest>;

struct ClientMessage {
  std::optional<std::uint32_t> id;
  ClientBody body;
  bool operator==(const ClientMessage&) const = default;
};

/// Parses and fully validates one client text message (size, UTF-8, JSON,
/// type, every field and range of PROTOCOL.md). Throws ProtocolError with the
/// specific code. Checks that need the server's state (dataset exists, token,
/// TF accepted by the renderer) are the server's.
ClientMessage parseClientMessage(std::string_view text, const Limits& limits = {});
/// The JSON text of a message (what parseClientMessage accepts back).
std::string encode(const ClientMessage& message);
/// The wire `type` of a client message: "hello", "list", "open", ...
std::string_view messageType(const ClientBody& body);

// ---- server -> client ------------------------------------------------------

struct Histogram {
  std::array<double, 2> range{0, 1};
  std::vector<std::uint64_t> counts;  ///< 256 bins
  int level = 0;
  bool operator==(const Histogram&) const = default;
};
struct DatasetInfo {
  std::string name;
  std::array<std::uint64_t, 3> dims{1, 1, 1};
  std::string type = "u8";
  std::array<double, 3> spacing{1, 1, 1};
  std::array<double, 2> valueRange{0, 1};
  int levels = 1;
  int brickSize = 32;
  Histogram histogram;
  bool operator==(const DatasetInfo&) const = default;
};
struct ServerLimits {
  std::size_t maxMessageBytes = 64 * 1024;
  int maxImageEdge = 2048;
  std::size_t maxTfPoints = 1024;
  int maxFramesInFlight = 2;
  bool operator==(const ServerLimits&) const = default;
};
struct Welcome {
  std::uint32_t protocol = kVersion;
  std::string server;
  std::uint32_t session = 0;
  ServerLimits limits;
  bool operator==(const Welcome&) const = default;
};
struct Datasets {
  std::vector<DatasetInfo> datasets;
  bool operator==(const Datasets&) const = default;
};
struct Opened {
  DatasetInfo dataset;
  CameraMsg camera;
  std::string tf;
  std::vector<std::string> presets;
  bool operator==(const Opened&) const = default;
};
struct Closed {
  bool operator==(const Closed&) const = default;
};
struct StatsReply {
  // session
  std::uint64_t framesSent = 0, bytesSent = 0, framesDropped = 0;
  int framesInFlight = 0;
  // server
  std::uint64_t sessions = 0, framesRendered = 0, renderQueue = 0;
  // cache
  std::uint64_t slots = 0, resident = 0, hits = 0, misses = 0, uploads = 0, evictions = 0,
                atlasBytes = 0, cpuHits = 0, cpuMisses = 0, cpuResidentBytes = 0;
  bool operator==(const StatsReply&) const = default;
};
struct ErrorMsg {
  Errc code = Errc::kInternal;
  std::string message;
  bool operator==(const ErrorMsg&) const = default;
};
struct Bye {
  std::string reason;  ///< "shutdown", "idle", "handshake_timeout", ...
  bool operator==(const Bye&) const = default;
};

using ServerBody = std::variant<Welcome, Datasets, Opened, Closed, StatsReply, ErrorMsg, Bye>;
struct ServerMessage {
  std::optional<std::uint32_t> id;
  ServerBody body;
  bool operator==(const ServerMessage&) const = default;
};

std::string encode(const ServerMessage& message);
/// Parses a server text message (clients). Unknown fields are ignored
/// (PROTOCOL.md conventions); throws ProtocolError for malformed ones.
ServerMessage parseServerMessage(std::string_view text, const Limits& limits = {});
/// The wire `type` of a server message: "welcome", "datasets", ...
std::string_view messageType(const ServerBody& body);

// ---- binary frames ---------------------------------------------------------

enum class Encoding : std::uint8_t { kJpeg = 1, kPng = 2 };
enum class FrameKind : std::uint8_t { kInteraction = 0, kRefinement = 1, kFinal = 2 };
std::string_view toString(FrameKind kind);
/// "jpeg", "png".
std::string_view toString(Encoding encoding);

/// PROTOCOL.md "Server -> client frames".
struct FrameHeader {
  std::uint32_t frameId = 0;
  std::uint32_t requestId = 0;
  std::uint16_t width = 0, height = 0;
  Encoding encoding = Encoding::kJpeg;
  FrameKind kind = FrameKind::kInteraction;
  ViewKind view = ViewKind::k3d;
  bool complete = false, lossless = false;
  float completeness = 0;
  float maxError = 0;  ///< NaN: unknown
  float renderMs = 0, encodeMs = 0, serverMs = 0;
  float cacheHitRate = 0;
  std::uint16_t finestLevel = 0xFFFF, coarsestLevel = 0xFFFF;
  std::uint32_t bricksDrawn = 0;
  std::uint32_t payloadBytes = 0;
  bool operator==(const FrameHeader&) const = default;
};

/// Writes the 64-byte header into `out`.
void encodeFrameHeader(const FrameHeader& header, std::span<std::uint8_t, kFrameHeaderBytes> out);
/// Header + payload in one buffer (payloadBytes is set from `payload`).
std::vector<std::uint8_t> encodeFrame(FrameHeader header, std::span<const std::uint8_t> payload);
/// Validates a whole binary message and returns its header; the payload is
/// `message.subspan(headerBytes)` where headerBytes is the message's field
/// (>= 64). Throws ProtocolError(kBadFrame) naming the problem.
FrameHeader decodeFrame(std::span<const std::uint8_t> message,
                        std::size_t* payloadOffset = nullptr);
/// One line for logs: "frame 7 req 3 final 3d 512x512 png ...".
std::string toString(const FrameHeader& header);

}  // namespace volstream::protocol

template <>
struct std::is_error_code_enum<volstream::protocol::Errc> : std::true_type {};
