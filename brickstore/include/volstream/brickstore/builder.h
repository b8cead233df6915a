// volstream build: a volume source -> a brick store, streamed with bounded memory.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <string_view>

#include <volstream/brickstore/byte_source.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/volume_source.h>
#include <volstream/codec/codec.h>

namespace volstream::brickstore {

/// BuildOptions::codec value for the per-brick choice among codecs.
inline constexpr std::string_view kAutoCodec = "auto";

struct BuildOptions {
  std::uint32_t brickSize = 32;  ///< interior edge B (power of two)
  std::uint32_t apron = 2;       ///< apron A (2 allows on-the-fly central differences)
  /// Registry id of the brick codec. A codec that needs training (vq) is
  /// trained first on a bounded reservoir sample of level-0 blocks; its state
  /// (one per volume, used for every level) is stored in the file.
  /// kAutoCodec with codecParams {"max_error": E}: per brick, the smallest
  /// payload of wavelet (max_error=E), zfp (tolerance=E) and zstd (lossless),
  /// so every voxel is within E whichever is chosen.
  std::string codec = "zstd";
  codec::CodecParams codecParams;
  int threads = 0;                              ///< encoder threads; 0 = hardware concurrency
  std::uint64_t memoryLimitBytes = 1ull << 30;  ///< budget for the streaming pipeline
  /// Value of empty space. Default: the source's own background if it has one
  /// (OpenVDB), else the volume minimum, found by a first scan pass.
  std::optional<double> background;
  /// Measure each brick's error against the level-0 voxels it stands for. For
  /// integer voxels and lossless codecs the build pass measures them as level 0
  /// streams past; otherwise (f32, lossy codecs) it costs one more pass over
  /// the source. Off: levels >= 1 record NaN ("not measured").
  bool measureErrors = true;
  std::string metadataSource;  ///< recorded in the store's metadata ("source")
  /// Where the store is written (byte_source.h); nullptr: localFileSystem().
  /// Tests pass a fault-injecting one. Must outlive the call.
  FileSystem* fileSystem = nullptr;
  /// Format version written: kStoreVersion, or 1 (dense index) or 2 (no
  /// apron coding) for readers that predate them. Anything else is
  /// kInvalidArgument, and so is a version below 3 with rebuilt aprons.
  std::uint32_t storeVersion = kStoreVersion;
  /// What each payload codes (ApronCoding); unset: defaultApronCoding(codec),
  /// or kStored for storeVersion < 3. A store with no apron always codes its
  /// bricks whole.
  std::optional<ApronCoding> apronCoding;
};

/// The apron coding a build uses unless told: rebuilt for the lossy transform
/// codecs (wavelet, zfp, auto), whose payloads shrink most by not coding the
/// apron twice; stored for the lossless ones (raw, zstd: one read per brick)
/// and for vq (its bricks are decoded on the GPU from their own payloads).
ApronCoding defaultApronCoding(std::string_view codec);

/// Progress of a build: `stage` is "scan", "train" (codecs that need training,
/// e.g. vq), "build" or "errors" (the separate error pass, when there is one);
/// done/total in voxels.
struct BuildProgress {
  const char* stage = "";
  std::uint64_t done = 0, total = 0;
};

struct BuildSummary {
  std::uint64_t inputBytes = 0;  ///< level-0 voxels x bytes per voxel
  std::uint64_t fileBytes = 0;   ///< size of the written store
  std::uint64_t payloadBytes = 0;
  std::uint64_t bricksTotal = 0, bricksStored = 0, bricksEmpty = 0;
  int levels = 0;
  double seconds = 0;
  std::uint64_t pipelineBytes = 0;  ///< planned peak of the level buffers
  double background = 0;
  double valueMin = 0, valueMax = 0;              ///< level 0's finite value range
  double level0MaxError = 0, level0RmsError = 0;  ///< the codec's error over level 0
};

/// Builds `outPath` from `source`. The file appears only when complete (temp file,
/// fsync, rename); on any error or cancellation the old `outPath`, if any, is
/// untouched. Throws Error (kInvalidArgument for options or a memory limit too
/// small for the slab geometry, kCancelled, I/O errors) or codec::CodecError.
/// progress may be called from the calling thread only.
BuildSummary buildStore(VolumeSource& source, const std::string& outPath,
                        const BuildOptions& options, const codec::CodecRegistry& codecs,
                        const std::function<void(const BuildProgress&)>& progress = {},
                        const std::atomic<bool>* cancel = nullptr);

}  // namespace volstream::brickstore
