// The brick codec interface and its registry (DESIGN.md: codec/ owns "encode/decode
// one brick, error metrics"). A codec implements the minimum; batching, typing
// and metrics live around it (codec/metrics.h).
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include <volstream/codec/voxel_type.h>

namespace volstream::codec {

/// Shape of one brick as a codec sees it: an nx*ny*nz block (interior + apron),
/// x fastest, voxels in host byte order.
struct BrickShape {
  VoxelType type = VoxelType::kU8;
  std::uint32_t nx = 0, ny = 0, nz = 0;

  std::size_t voxelCount() const { return std::size_t(nx) * ny * nz; }
  std::size_t byteSize() const { return voxelCount() * bytesPerVoxel(type); }
  bool operator==(const BrickShape&) const = default;
  /// "36x36x36 u16".
  std::string toString() const;
};

/// Codec parameters by name, as given on the command line ("level" -> "9").
/// Each codec validates its own; an unknown name or an out-of-range value is a
/// CodecError(kBadParameter) naming the parameter and the accepted values.
using CodecParams = std::map<std::string, std::string, std::less<>>;

/// A configured codec. Stateless after construction: encode/decode are const
/// and thread-safe (scratch space is per call).
class Codec {
 public:
  virtual ~Codec() = default;

  /// Registry id, e.g. "zstd".
  virtual std::string_view id() const = 0;
  /// True if decode(encode(x)) == x bit for bit for every input.
  virtual bool lossless() const = 0;

  /// Encodes one brick. `voxels.size()` must equal shape.byteSize(). Deterministic:
  /// the same voxels and parameters give the same bytes.
  virtual std::vector<std::byte> encode(const BrickShape& shape,
                                        std::span<const std::byte> voxels) const = 0;

  /// Decodes `payload` into `out` (out.size() == shape.byteSize()). Every payload
  /// byte is treated as hostile: never reads outside `payload`, never allocates
  /// beyond shape.byteSize() plus a small constant. Returns an Errc on failure.
  virtual std::error_code decode(const BrickShape& shape, std::span<const std::byte> payload,
                                 std::span<std::byte> out) const = 0;
};

/// Thrown by factories and encode for bad parameters or impossible inputs (cold path).
class CodecError : public std::runtime_error {
 public:
  CodecError(std::error_code code, const std::string& message)
      : std::runtime_error(message), code_(code) {}
  std::error_code code() const noexcept { return code_; }

 private:
  std::error_code code_;
};

/// Codecs by string id, each with a stable numeric id that the store records
/// per brick (brickstore/FORMAT.md lists them; never renumber).
class CodecRegistry {
 public:
  using Factory = std::function<std::unique_ptr<Codec>(const CodecParams&)>;

  struct Entry {
    std::string id;
    std::uint8_t numericId = 0;
    std::string summary;     ///< one line for --help
    std::string parameters;  ///< "level: 1..19 (default 3)" etc.
    Factory factory;
    /// factory({}), made once by add(): decoders need no encoder parameters (all
    /// they need is in the payload) and Codec is thread-safe, so one instance
    /// serves every reader.
    std::shared_ptr<const Codec> decoder{};
  };

  /// A registry with every built-in codec (raw, zstd, and those added later).
  static CodecRegistry withBuiltins();

  /// Adds a codec and creates its shared decoder; VS_CHECKs that neither id is
  /// taken and that the default parameters are valid.
  void add(Entry entry);
  const Entry* find(std::string_view id) const;
  const Entry* findNumeric(std::uint8_t numericId) const;
  std::vector<std::string> ids() const;

  /// Creates a configured codec. Throws CodecError(kUnknownCodec) listing the known
  /// ids, or the codec's own kBadParameter error.
  std::unique_ptr<Codec> create(std::string_view id, const CodecParams& params = {}) const;

 private:
  std::vector<Entry> entries_;
};

}  // namespace volstream::codec
