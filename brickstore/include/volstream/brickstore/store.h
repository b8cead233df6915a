// Reading a brick store (.vbs): header, levels, brick index, payloads.
// The file format is brickstore/FORMAT.md.
#pragma once

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <system_error>
#include <vector>

#include <volstream/brickstore/byte_source.h>
#include <volstream/brickstore/octree_layout.h>
#include <volstream/brickstore/volume.h>
#include <volstream/codec/codec.h>

namespace volstream::brickstore {

/// The store format version this code writes; readers accept 1..kStoreVersion.
/// Version 2 (FORMAT.md changelog) stores an entry only for bricks that are
/// not implicitly empty; version 1's dense index is still read. Version 3 adds
/// the header's apron coding (ApronCoding); versions 1 and 2 store aprons.
inline constexpr std::uint32_t kStoreVersion = 3;

/// What a brick's payload holds (FORMAT.md "Apron coding", header byte 41).
enum class ApronCoding : std::uint8_t {
  /// The whole stored brick, (B+2A)^3 voxels, apron included.
  kStored = 0,
  /// Only the B^3 interior: a reader rebuilds the apron from the decoded
  /// interiors of the neighbouring bricks, so no voxel is coded twice.
  kRebuilt = 1,
};

/// Numeric codec id 0: the brick is empty (every stored voxel equals the
/// background) and has no payload.
inline constexpr std::uint8_t kEmptyCodecId = 0;

/// What the index says about one brick (FORMAT.md "Brick entry").
struct BrickInfo {
  std::uint64_t payloadOffset = 0;
  std::uint32_t payloadSize = 0;
  std::uint8_t codecId = kEmptyCodecId;
  std::uint64_t checksum = 0;  ///< XXH64 (seed 0) of the payload; 0 when empty
  float min = 0, max = 0;      ///< finite range over all stored voxels (interior + apron)
  float mean = 0;              ///< mean of the finite interior voxels
  float maxError = 0;          ///< max |level-0 voxel - this brick's voxel| over the footprint
  float rmsError = 0;          ///< RMS of the same differences

  bool empty() const { return codecId == kEmptyCodecId; }
  std::string toString() const;
};

/// Per-level summary (FORMAT.md "Level record").
struct LevelInfo {
  Dims dims;
  std::array<std::uint32_t, 3> bricks{};
  std::uint64_t storedBricks = 0;
  std::uint64_t storedBytes = 0;
  float maxError = 0, rmsError = 0;
};

/// Fixed facts about the volume a store holds.
struct StoreHeader {
  std::uint32_t version = kStoreVersion;
  Dims dims;
  VoxelType type = VoxelType::kU8;
  std::uint32_t brickSize = 32, apron = 2;
  ApronCoding apronCoding = ApronCoding::kStored;
  std::uint32_t levelCount = 0;
  std::array<double, 3> spacing{1, 1, 1};
  double background = 0;
  double valueMin = 0, valueMax = 0;  ///< finite range of the level-0 voxels
  std::uint64_t nanCount = 0, infCount = 0;
};

/// Why one brick read failed, with its context (for logs and exceptions).
struct BrickReadError {
  /// The specific error: errno (std::system_category) for an I/O failure,
  /// Errc::kTruncated, Errc::kChecksumMismatch, Errc::kNoSuchBrick, or the
  /// codec's codec::Errc for a payload it rejects. Compare with a Condition
  /// to classify it.
  std::error_code code;
  std::string store;                      ///< the store's name (path or URL)
  BrickKey key;                           ///< the brick
  std::uint64_t offset = 0;               ///< its payload's byte offset (0 if none)
  std::uint32_t size = 0;                 ///< its payload's size
  std::optional<std::uint64_t> failedAt;  ///< where the failing read stopped (I/O errors)
  /// "head.vbs: brick L0(1,1,1) (4096 bytes at byte 81920): Input/output error (errno 5)
  /// at byte 81920".
  std::string toString() const;
};

/// An open store. Immutable after open(): every method is const and thread-safe;
/// reads go through one ByteSource (pread on one descriptor for a file; no lock).
/// Share it via shared_ptr. Move-only: it owns its source and state.
class Store {
 public:
  /// Opens and validates `path` (magic, version, footer, section checksums, level
  /// table against the geometry, every index entry in range). Throws Error naming
  /// the file and the first problem: kBadMagic, kUnsupportedVersion, kTruncated,
  /// kChecksumMismatch, kIndexOutOfRange, kCorruptStore, kIo. `path` may be an
  /// http(s):// URL (openByteSource, http_source.h), which adds kNotFound,
  /// kAccessDenied and kRangeRejected.
  ///
  /// A store whose bricks use a codec with trained state (vq) carries that
  /// state in a codec-state section; open() validates it and builds the
  /// store's own decoder for that codec with the registry's stateFactory
  /// (kCorruptStore when the state is invalid, belongs to an unknown or
  /// stateless codec, appears twice, or is missing for a codec that bricks use).
  /// This overload uses codec::CodecRegistry::withBuiltins().
  static std::shared_ptr<const Store> open(const std::string& path);
  /// As open(path), with the stateful codecs taken from `codecs` (only used
  /// during the call).
  static std::shared_ptr<const Store> open(const std::string& path,
                                           const codec::CodecRegistry& codecs);
  /// As open(path, codecs), reading from `source` (the file-access seam:
  /// byte_source.h). The path overload opens the file once and calls this, so
  /// the descriptor validated is the one every later read uses. Errors of the
  /// source are reported as kIo (with its message) or kTruncated.
  static std::shared_ptr<const Store> open(std::shared_ptr<const ByteSource> source,
                                           const codec::CodecRegistry& codecs);

  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;
  Store(Store&&) noexcept;  ///< a moved-from Store may only be destroyed or assigned
  Store& operator=(Store&&) noexcept;

  /// The source's name: the path it was opened from (or a source's URL).
  const std::string& path() const;
  /// The bytes this store reads; identity() says which version of path() they are.
  const ByteSource& source() const { return *source_; }
  const StoreHeader& header() const { return header_; }
  const OctreeLayout& layout() const { return layout_; }
  const LevelInfo& level(int level) const { return levels_.at(std::size_t(level)); }
  /// Build metadata (JSON text): source, codec and parameters, builder version.
  const std::string& metadata() const { return metadata_; }
  std::uint64_t fileSize() const { return fileSize_; }
  /// Shape of every decoded brick: (B+2A)^3 of the store's type.
  codec::BrickShape brickShape() const;
  /// Shape a payload decodes to: brickShape(), or B^3 when the store's aprons
  /// are rebuilt (ApronCoding::kRebuilt).
  codec::BrickShape payloadShape() const;

  /// The index entry of `key`; nullptr if the key is outside the octree.
  const BrickInfo* find(const BrickKey& key) const;
  /// The index entry of brick number `linearIndex` (layout().linearIndex(),
  /// below layout().totalBricks()). A brick the file lists no entry for gets
  /// its level's implicit empty entry (FORMAT.md "Brick index, version 2").
  const BrickInfo& info(std::uint64_t linearIndex) const;
  /// How many bricks have an entry of their own: the stored ones and any empty
  /// brick whose entry differs from its level's implicit one.
  std::uint64_t indexEntries() const { return entries_.size(); }
  /// Bytes the index holds in memory: bitmap, rank table and entries.
  std::uint64_t indexMemoryBytes() const;
  /// Bytes of the index section in the file.
  std::uint64_t indexFileBytes() const { return indexFileBytes_; }

  /// Reads the payload of a stored brick into `out` (resized) and verifies its
  /// checksum. Errors: kNoSuchBrick, the source's errno (system_category; matches
  /// Condition::kIoFailed), kTruncated, kChecksumMismatch. `error`, if given, gets
  /// the error with its context (errno, key, offset) on failure.
  std::error_code readPayload(const BrickKey& key, std::vector<std::byte>& out,
                              BrickReadError* error = nullptr) const;

  /// The decoder for bricks of codec `codecId`: the store's own (built from
  /// its codec-state section) for a codec with trained state, else the shared
  /// decoder of `codecs`; nullptr if neither knows the id. Valid while the
  /// store and `codecs` live.
  const codec::Codec* decoder(std::uint8_t codecId, const codec::CodecRegistry& codecs) const;
  /// The raw Codec::state() bytes the store holds for `codecId` (empty if
  /// none), e.g. the vq codebooks a GPU decoder uploads (FORMAT.md "vq").
  std::span<const std::byte> codecState(std::uint8_t codecId) const;

  /// Reads, verifies and decodes one brick into `out` (brickShape().byteSize()
  /// bytes); an empty brick is filled with the background. The decoder is
  /// decoder(codecId, codecs). Errors as readPayload, plus the codec's own
  /// codec::Errc when it rejects the payload (codec::Errc::kUnknownCodec when no
  /// decoder knows the codec id); all of those match Condition::kDecodeFailed.
  ///
  /// When the store's aprons are rebuilt, the apron comes from the decoded
  /// interiors of up to 26 neighbours (FORMAT.md "Apron coding"), kept in a
  /// bounded cache of decoded interiors (interiorCacheBytes); a neighbour that
  /// fails to read fails this brick too, with the neighbour's error and key.
  std::error_code readBrick(const BrickKey& key, const codec::CodecRegistry& codecs,
                            std::span<std::byte> out, BrickReadError* error = nullptr) const;

  /// The most bytes one readBricks call reads at once; a wider span is read
  /// brick by brick.
  static constexpr std::uint64_t kMaxReadSpanBytes = std::uint64_t{64} << 20;
  /// Reads, verifies and decodes several bricks as readBrick does each, but
  /// fetches the payloads of all stored ones with one read of the bytes from
  /// the lowest payload offset to the highest payload end (the bytes between
  /// payloads are read and dropped): one round trip instead of one per brick
  /// on a remote source. The caller picks bricks that lie close together
  /// (BrickCache does, by source().readHints()). keys[i], outs[i]
  /// (brickShape().byteSize() bytes) and errors[i] belong together; errors[i]
  /// gets {} or readBrick's error for that brick. Each payload is checksummed
  /// and decoded on its own: a corrupt brick fails only itself; an I/O error
  /// fails the bricks not wholly read before it stopped. Empty bricks are
  /// filled, keys outside the octree get kNoSuchBrick. Thread-safe.
  void readBricks(std::span<const BrickKey> keys, const codec::CodecRegistry& codecs,
                  std::span<const std::span<std::byte>> outs,
                  std::span<std::error_code> errors) const;

  /// The most bytes of decoded interiors a store with rebuilt aprons keeps
  /// for its neighbours' sake (at least 27 interiors: one brick and all its
  /// neighbours).
  static constexpr std::uint64_t kInteriorCacheBytes = std::uint64_t{32} << 20;

 private:
  Store();
  class InteriorCache;
  /// The decoded interior of a stored brick (payloadShape()): from the cache,
  /// or read, decoded and cached. `payload`, if given, is the brick's payload
  /// already read and verified.
  std::error_code interior(const BrickKey& key, const BrickInfo& info,
                           const codec::CodecRegistry& codecs,
                           std::shared_ptr<const std::vector<std::byte>>& out,
                           BrickReadError* error,
                           std::optional<std::span<const std::byte>> payload = std::nullopt) const;
  /// readBrick for a store with rebuilt aprons: the brick's interior and its
  /// apron from the neighbours' interiors.
  std::error_code assembleBrick(const BrickKey& key, const codec::CodecRegistry& codecs,
                                std::span<std::byte> out, BrickReadError* error) const;
  std::shared_ptr<const ByteSource> source_;
  std::uint64_t fileSize_ = 0;
  StoreHeader header_;
  OctreeLayout layout_{Dims{1, 1, 1}, 4, 0};
  std::vector<LevelInfo> levels_;
  /// The index, in proportion to the bricks with an entry: bit n of present_
  /// (word n/64) marks brick n as having entries_[rank_[n/64] + bits of the
  /// word below n]; an unmarked brick of level L has implicit_[L].
  std::vector<std::uint64_t> present_;
  std::vector<std::uint64_t> rank_;
  std::vector<BrickInfo> entries_;
  std::vector<BrickInfo> implicit_;
  std::uint64_t indexFileBytes_ = 0;
  std::string metadata_;
  std::uint64_t payloadEnd_ = 0;
  /// Codecs with trained state: their state bytes and the decoder made from them.
  struct CodecState {
    std::uint8_t codecId = 0;
    std::vector<std::byte> state;
    std::shared_ptr<const codec::Codec> decoder;
  };
  std::vector<CodecState> codecStates_;
  std::unique_ptr<InteriorCache> interiors_;
};

/// Fills `out` (shape.byteSize()) with `value` converted to the shape's type.
void fillBrick(const codec::BrickShape& shape, double value, std::span<std::byte> out);

}  // namespace volstream::brickstore
