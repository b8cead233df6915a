// Deferred filtering, first half (course notes ch. 52): reconstructs one VQ
// brick from its entropy-decoded arrays in the compressed pool into its atlas
// slot; the ray caster then filters the slot with hardware trilinear
// interpolation like any other. One invocation per voxel, work groups of
// 2^3 blocks (8^3 voxels: on llvmpipe 1.0-1.2 ms per 36^3 brick against 2.2
// ms with one 4^3 block per group). The arithmetic is the CPU decoder's,
// operation for operation (codec/src/vq_codec.cpp decodeTyped, codec/vq.h
// VqBrickArrays), so the slot
// equals Codec::decode's output bit for bit: `precise` forbids fused
// multiply-adds and re-association, min/max clamp finite values as fmin/fmax
// do, and rounding is half away from zero as std::round.
//
// Prelude (vq_gpu_decoder.cpp): VS_VOXEL_TYPE 0 u8 (r8ui view of the R8 atlas),
// 1 u16 (r16ui of R16), 2 i16 (r16i of R16_SNORM): same-size image formats,
// so the integer written is the texel's bits.

layout(local_size_x = 8, local_size_y = 8, local_size_z = 8) in;

// Pool slot: words 0..3 base, step, lo, hi (f32 bits), then the body bytes
// (means at 0, 8-vector indices at uOffsets.x, 64-vector indices at uOffsets.y).
layout(std430, binding = 0) readonly buffer Pool {
  uint poolWords[];
};
// The store's codebooks: size8 8-vectors, then size64 64-vectors.
layout(std430, binding = 1) readonly buffer Codebooks {
  float codebook[];
};

#if VS_VOXEL_TYPE == 2
layout(r16i, binding = 0) uniform writeonly iimage3D uSlot;
#elif VS_VOXEL_TYPE == 1
layout(r16ui, binding = 0) uniform writeonly uimage3D uSlot;
#else
layout(r8ui, binding = 0) uniform writeonly uimage3D uSlot;
#endif

uniform uint uSlotWord;    // first word of the pool slot
uniform uvec3 uBlocks;     // blocks per axis
uniform uvec3 uWidths;     // bytes per mean, 8-vector index, 64-vector index (1 or 2)
uniform uvec2 uOffsets;    // body byte offsets of the two index arrays
uniform uint uCb64Offset;  // floats before the first 64-vector (size8 * 8)
uniform uvec3 uExtent;     // brick voxels per axis
uniform ivec3 uOrigin;     // the slot's first texel in the atlas

// A little-endian unsigned of `width` bytes at body byte `offset` (2-byte
// fields start at even offsets: the arrays are 4-byte aligned).
uint bodyUnsigned(uint offset, uint width) {
  const uint word = poolWords[uSlotWord + 4u + (offset >> 2u)];
  if (width == 1u) return (word >> ((offset & 3u) * 8u)) & 0xFFu;
  return (word >> ((offset & 2u) * 8u)) & 0xFFFFu;
}

void main() {
  const uvec3 voxel = gl_GlobalInvocationID;
  if (any(greaterThanEqual(voxel, uExtent))) return;  // outside the brick
  const uvec3 block = voxel / 4u;
  const uvec3 local = voxel % 4u;
  const uint n = (block.z * uBlocks.y + block.y) * uBlocks.x + block.x;
  const float base = uintBitsToFloat(poolWords[uSlotWord]);
  const float step = uintBitsToFloat(poolWords[uSlotWord + 1u]);
  const float lo = uintBitsToFloat(poolWords[uSlotWord + 2u]);
  const float hi = uintBitsToFloat(poolWords[uSlotWord + 3u]);
  const uint q = bodyUnsigned(n * uWidths.x, uWidths.x);
  const uint i8 = bodyUnsigned(uOffsets.x + n * uWidths.y, uWidths.y);
  const uint i64 = bodyUnsigned(uOffsets.y + n * uWidths.z, uWidths.z);
  const uint v = (local.z * 4u + local.y) * 4u + local.x;
  const uint octant = (local.z / 2u) * 4u + (local.y / 2u) * 2u + local.x / 2u;

  precise float mean = base + float(q) * step;
  precise float value = (mean + codebook[i8 * 8u + octant]) + codebook[uCb64Offset + i64 * 64u + v];
  // Integer stores: every term is small and finite, so value is too.
  value = max(lo, min(hi, value));
  precise float magnitude = abs(value);
  precise float whole = floor(magnitude);
  if (magnitude - whole >= 0.5) whole += 1.0;  // exact: magnitude < 2^24
  const ivec3 texel = uOrigin + ivec3(voxel);
#if VS_VOXEL_TYPE == 2
  imageStore(uSlot, texel, ivec4(value < 0.0 ? -int(whole) : int(whole)));
#else
  imageStore(uSlot, texel, uvec4(uint(whole)));
#endif
}
