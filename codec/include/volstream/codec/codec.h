// The brick codec interface and its registry (DESIGN.md: codec/ owns "encode/decode
// one brick, error metrics"). A codec implements the minimum; batching, typing
// and metrics live around it (codec/metrics.h).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <system_error>
#include <vector>

#include <volstream/codec/voxel_type.h>

namespace volstream::codec {

class WorkerPool;  // worker_pool.h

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

/// What a trainable codec must see of a volume before it can encode: a uniform
/// sample of cubic blocks (course notes ch. 48.3: vector quantisation learns its
/// codebooks from the data; a volume-wide PSNR target chooses one quantiser
/// step from the bricks themselves). The caller draws at most `maxBlocks`
/// blocks by reservoir sampling, so training memory does not grow with the
/// volume.
struct TrainingRequest {
  std::uint32_t blockEdge = 0;  ///< each sampled block is blockEdge^3 voxels (0: storeBricks)
  std::size_t maxBlocks = 0;    ///< upper bound on the sample size
  /// Sample the store's own level-0 bricks instead: blocks of the stored edge
  /// (interior plus apron on each side) on the brick grid, the apron clamped at
  /// the volume's faces exactly as the builder fills it.
  bool storeBricks = false;
};

/// A training sample: `blockCount()` cubes of blockEdge^3 voxels of `type`, one
/// after another, each x fastest, voxels in host byte order. Borrowed for the
/// duration of Codec::trained(). Blocks whose voxels all equal the background
/// are never sampled (they are stored as empty bricks).
struct TrainingSample {
  VoxelType type = VoxelType::kU8;
  std::uint32_t blockEdge = 0;
  std::span<const std::byte> voxels;
  /// Worker threads the trainer may use (null: the calling thread alone);
  /// results do not depend on the pool's size.
  WorkerPool* pool = nullptr;

  /// What the sample stands for, filled in by the builder. Zero / empty: the
  /// sample is the whole volume and its blocks' voxels are all of it.
  std::uint64_t volumeVoxels = 0;     ///< voxels of level 0
  std::uint64_t volumeBlocks = 0;     ///< non-background blocks the sample was drawn from
  double valueMin = 0, valueMax = 0;  ///< finite value range of level 0 (max < min: unknown)
  /// storeBricks samples: the apron width, and per block the extent (x, y, z)
  /// of its interior inside the volume, which starts `apron` voxels in.
  std::uint32_t apron = 0;
  std::span<const std::array<std::uint32_t, 3>> interiors{};

  std::size_t blockBytes() const {
    return std::size_t(blockEdge) * blockEdge * blockEdge * bytesPerVoxel(type);
  }
  std::size_t blockCount() const { return blockBytes() ? voxels.size() / blockBytes() : 0; }
};

/// A configured codec. Immutable after construction: encode/decode are const
/// and thread-safe (scratch space is per call).
///
/// Most codecs need nothing but their parameters. A *trainable* codec (vq) is
/// created untrained: trainingRequest() says what sample it needs, trained()
/// returns a new codec that holds the learnt state (codebooks) and can encode
/// and decode, and state() exports that state as bytes, which the registry
/// entry's stateFactory turns back into the same trained codec. The brick
/// store keeps one state per codec per volume (brickstore/FORMAT.md, "Codec
/// state"). An untrained vq codec's encode throws and its decode fails with
/// Errc::kMissingCodecState. A codec whose parameters speak of the whole
/// volume (wavelet psnr) also asks for a sample, but its trained copy has no
/// state (payloads decode alone) and untrained it encodes brick by brick.
/// The defaults below describe a stateless codec.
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

  /// The sample this codec must be trained on before it can encode; nullopt
  /// (the default) for codecs that need no training and for trained codecs.
  virtual std::optional<TrainingRequest> trainingRequest() const { return std::nullopt; }
  /// True if trained() must be called before encode/decode.
  bool needsTraining() const { return trainingRequest().has_value(); }

  /// Returns a trained copy of this codec (same parameters) learnt from
  /// `sample`. Deterministic: the same sample and parameters give the same
  /// state() whatever sample.threads is. Throws CodecError(kBadParameter) for a
  /// codec that is not trainable (the default) or a sample whose block edge is
  /// not the requested one.
  virtual std::unique_ptr<Codec> trained(const TrainingSample& sample) const;

  /// The trained state as bytes for the registry's stateFactory; empty (the
  /// default) for codecs without state.
  virtual std::vector<std::byte> state() const { return {}; }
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
  /// Rebuilds a trained codec from Codec::state() bytes; throws
  /// CodecError(kBadCodecState) naming the first problem. The bytes are hostile.
  using StateFactory = std::function<std::unique_ptr<Codec>(std::span<const std::byte> state)>;

  struct Entry {
    std::string id;
    std::uint8_t numericId = 0;
    std::string summary;     ///< one line for --help
    std::string parameters;  ///< "level: 1..19 (default 3)" etc.
    Factory factory;
    /// Set only for codecs with trained state (vq): their bricks decode only
    /// with the state the store carries, so readers build the decoder from it.
    StateFactory stateFactory{};
    /// factory({}), made once by add(): decoders need no encoder parameters (all
    /// they need is in the payload) and Codec is thread-safe, so one instance
    /// serves every reader. For a stateful codec this instance is untrained and
    /// rejects every payload with Errc::kMissingCodecState.
    std::shared_ptr<const Codec> decoder{};

    bool stateful() const { return bool(stateFactory); }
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

  /// Rebuilds the trained codec with numeric id `numericId` from its state
  /// bytes. Throws CodecError: kUnknownCodec for an unregistered id,
  /// kBadCodecState for a codec without state or state bytes it rejects.
  std::unique_ptr<Codec> createFromState(std::uint8_t numericId,
                                         std::span<const std::byte> state) const;

 private:
  std::vector<Entry> entries_;
};

}  // namespace volstream::codec
