// Deferred filtering of VQ bricks (course notes ch. 52; DESIGN.md "Rendering
// model"): a compressed pool on the GPU that keeps each resident VQ brick's
// entropy-decoded arrays (codec/vq.h), the stores' codebooks beside it, and
// the compute shader (shaders/vq_decode.comp.glsl) that reconstructs a brick
// from the pool into an atlas slot when a frame needs it. Only the decoded
// slot is ever filtered, by the texture hardware; the pool is never sampled.
// GL thread only.
#pragma once

#include <GL/glcorearb.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

#include <volstream/codec/vq.h>
#include <volstream/render/page_table.h>

namespace volstream::render::detail {

/// Bytes of a pool slot before the body: base, step, lo, hi (f32).
inline constexpr std::size_t kPoolSlotHeaderBytes = 16;

/// Whether the GPU decoder reconstructs bricks of `type` exactly: u8, u16 and
/// i16 (integer atlases written through same-size integer image views). f32
/// bricks fall back to the CPU decoder (the GL may flush denormals and does
/// not order signed zeros as fmin/fmax do, and NaN/Inf runs would need a
/// second pass).
bool gpuDecodable(codec::VoxelType type);

/// One store's codebooks in a shader storage buffer (cb8, then cb64, f32).
class VqCodebookBuffer {
 public:
  VqCodebookBuffer() = default;
  explicit VqCodebookBuffer(const codec::VqCodebooks& books);
  ~VqCodebookBuffer();
  VqCodebookBuffer(const VqCodebookBuffer&) = delete;
  VqCodebookBuffer& operator=(const VqCodebookBuffer&) = delete;

  GLuint buffer() const { return buffer_; }
  std::uint64_t bytes() const { return bytes_; }
  std::uint32_t cb64Offset() const { return cb64Offset_; }

 private:
  GLuint buffer_ = 0;
  std::uint64_t bytes_ = 0;
  std::uint32_t cb64Offset_ = 0;  // floats before the first 64-vector
};

/// The compressed pool of one atlas: fixed-size slots of one shader storage
/// buffer, a page table from brick to pool slot (LRU by frame, pins as the
/// atlas's), and per slot what the atlas slot needs besides its texels (the
/// body layout and the sub-block ranges and variation computed when the
/// brick entered the pool).
class CompressedPool {
 public:
  /// `slotBytes` (a multiple of 4, at least kPoolSlotHeaderBytes) per slot,
  /// `slots` >= 1, `subBlocks` sub-blocks per brick.
  CompressedPool(std::size_t slotBytes, std::uint32_t slots, std::size_t subBlocks);
  ~CompressedPool();
  CompressedPool(const CompressedPool&) = delete;
  CompressedPool& operator=(const CompressedPool&) = delete;

  PageTable& pages() { return pages_; }
  const PageTable& pages() const { return pages_; }
  std::size_t slotBytes() const { return slotBytes_; }
  /// Bytes of the slot buffer (codebooks are counted by their owners).
  std::uint64_t bytes() const { return std::uint64_t(slotBytes_) * pages_.slotCount(); }
  GLuint buffer() const { return buffer_; }

  /// Writes `arrays` (header and body; body.size() + 16 <= slotBytes()) into
  /// `slot` and keeps its layout. Returns the bytes sent to the GPU.
  std::size_t upload(std::uint32_t slot, const codec::VqBrickArrays& arrays);
  const codec::VqBodyLayout& layout(std::uint32_t slot) const { return layouts_[slot]; }

  /// The sub-block ranges and variation of `slot` (subBlocks entries each).
  std::pair<float, float>* ranges(std::uint32_t slot) { return &ranges_[slot * subBlocks_]; }
  float* variation(std::uint32_t slot) { return &variation_[slot * subBlocks_]; }

 private:
  PageTable pages_;
  std::size_t slotBytes_ = 0, subBlocks_ = 0;
  GLuint buffer_ = 0;
  std::vector<codec::VqBodyLayout> layouts_;
  std::vector<std::pair<float, float>> ranges_;
  std::vector<float> variation_;
  std::vector<std::byte> staging_;
};

/// The decode programs (one per voxel type, compiled on first use) and the
/// frame's decode jobs: bricks are queued and reconstructed by one dispatch
/// per batch (bricks of one atlas, pool and codebook set), not one each.
class VqGpuDecoder {
 public:
  VqGpuDecoder() = default;
  ~VqGpuDecoder();
  VqGpuDecoder(const VqGpuDecoder&) = delete;
  VqGpuDecoder& operator=(const VqGpuDecoder&) = delete;

  /// Queues the reconstruction of pool slot `poolSlot` (a brick of `extent`
  /// voxels of `type`, gpuDecodable) into `atlasTexture` at texel `origin`.
  /// A job for another atlas, pool, codebook set or extent flushes the queue
  /// first. The pool slot and the atlas slot must stay as they are until the
  /// next flush (a frame pins both).
  void enqueue(codec::VoxelType type, const CompressedPool& pool, std::uint32_t poolSlot,
               const VqCodebookBuffer& books, GLuint atlasTexture,
               const std::array<std::uint32_t, 3>& origin,
               const std::array<std::uint32_t, 3>& extent);
  /// Reconstructs every queued brick (one dispatch per 65535 work-group
  /// layers), then orders texture fetches and updates after the writes
  /// (glMemoryBarrier). Returns how many bricks it decoded.
  std::size_t flush();
  std::size_t pending() const { return jobs_.size() / kJobWords; }
  /// Dispatches issued so far (for the counters).
  std::uint64_t dispatches() const { return dispatches_; }

 private:
  /// Words per job in the jobs buffer (vq_decode.comp.glsl "Jobs").
  static constexpr std::size_t kJobWords = 12;
  GLuint program(codec::VoxelType type);
  std::array<GLuint, 3> programs_{};
  // The batch: what every queued job shares, and the jobs' words.
  codec::VoxelType type_ = codec::VoxelType::kU8;
  const CompressedPool* pool_ = nullptr;
  const VqCodebookBuffer* books_ = nullptr;
  GLuint texture_ = 0;
  std::array<std::uint32_t, 3> extent_{}, blocks_{};
  std::vector<std::uint32_t> jobs_;
  GLuint jobBuffer_ = 0;
  std::size_t jobBufferBytes_ = 0;
  std::uint64_t dispatches_ = 0;
};

}  // namespace volstream::render::detail
