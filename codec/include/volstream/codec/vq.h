// The vq codec's arrays for decoders outside codec/: the GPU decoder of
// deferred filtering (course notes ch. 52; render/src/vq_gpu_decoder.cpp)
// keeps a brick's entropy-decoded index arrays and the volume's codebooks in
// GPU memory and does the reconstruction (two lookups and two adds per voxel)
// itself. The layout is brickstore/FORMAT.md "vq (id 4)"; what is checked is
// what Codec::decode checks.
#pragma once

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <system_error>

#include <volstream/codec/codec.h>

namespace volstream::codec {

/// The trained codebooks of a vq codec, entry-major: entry k of the 8-vector
/// book is cb8[8k .. 8k+7], of the 64-vector book cb64[64k .. 64k+63] (voxel
/// v = (z*4 + y)*4 + x of a block). Entry 0 of each is all zeros.
struct VqCodebooks {
  std::uint32_t size8 = 0, size64 = 0;
  std::span<const float> cb8, cb64;
};

/// The body geometry of one brick shape: 4^3 blocks (nbx * nby * nbz, x
/// fastest), per block a mean (meanWidth bytes), an 8-vector index and a
/// 64-vector index (1 or 2 bytes each, little-endian), in three arrays at
/// offsets 0, index8Offset and index64Offset, each zero-padded to 4 bytes.
struct VqBodyLayout {
  std::uint32_t nbx = 0, nby = 0, nbz = 0;
  std::size_t blocks = 0;
  std::size_t meanWidth = 1, index8Width = 1, index64Width = 1;
  std::size_t index8Offset = 0, index64Offset = 0, bodySize = 0;
};

/// One brick's payload after the entropy stage: decoded voxel n of block b is
/// clamp(((base + q_b * step) + cb8[i8_b][octant(v)]) + cb64[i64_b][v], lo, hi)
/// in binary32 (no fused multiply-add), rounded half away from zero for
/// integer types, then the non-finite runs (f32 only) are written over it.
struct VqBrickArrays {
  VqBodyLayout layout;
  float base = 0, step = 0, lo = 0, hi = 0;
  std::uint32_t runCount = 0;  ///< NaN/Inf runs (f32); a decoder without them must fall back
  /// layout.bodySize bytes: points into the payload (no zstd) or into a
  /// per-thread buffer that the next vq decode or unpack on this thread reuses.
  std::span<const std::byte> body;
};

/// The body layout of a `shape` brick under codebooks of these sizes (the
/// same for every payload of the shape).
VqBodyLayout vqBodyLayout(const BrickShape& shape, const VqCodebooks& books);

/// The codebooks of `codec` when it is a trained vq codec; nullopt otherwise.
/// The spans live as long as the codec.
std::optional<VqCodebooks> vqCodebooks(const Codec& codec);

/// Checks `payload` as vq decode does (header, zstd frame, padding, index
/// ranges, runs) and entropy-decodes its body without reconstructing voxels.
/// `codec` must be a trained vq codec (else Errc::kMissingCodecState);
/// otherwise the errors are Codec::decode's for the same payload.
std::error_code vqUnpack(const Codec& codec, const BrickShape& shape,
                         std::span<const std::byte> payload, VqBrickArrays& out);

}  // namespace volstream::codec
