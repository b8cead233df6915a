// Deferred filtering, first half (course notes ch. 52): reconstructs a batch
// of VQ bricks (one job each, uGroupsZ layers of work groups per brick) from
// their entropy-decoded arrays in the compressed pool into their atlas
// slots; the ray caster then filters the slots with hardware trilinear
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
// (means at 0, then the 8-vector and 64-vector indices at the job's offsets).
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

// One job per brick, 12 words (vq_gpu_decoder.cpp VqGpuDecoder::enqueue):
// the pool slot's first word; bytes per mean, 8-vector index and 64-vector
// index (1 or 2); the body byte offsets of the two index arrays; the atlas
// slot's first texel (x, y, z); 3 words of padding.
layout(std430, binding = 2) readonly buffer Jobs {
  uint jobWords[];
};

uniform uvec3 uBlocks;     // blocks per axis (every brick of the batch)
uniform uint uCb64Offset;  // floats before the first 64-vector (size8 * 8)
uniform uvec3 uExtent;     // brick voxels per axis
uniform uint uGroupsZ;     // work-group layers per brick
uniform uint uFirstJob;    // the job of this dispatch's first layers

// A little-endian unsigned of `width` bytes at body byte `offset` of the pool
// slot starting at word `slotWord` (2-byte fields start at even offsets: the
// arrays are 4-byte aligned).
uint bodyUnsigned(uint slotWord, uint offset, uint width) {
  const uint word = poolWords[slotWord + 4u + (offset >> 2u)];
  if (width == 1u) return (word >> ((offset & 3u) * 8u)) & 0xFFu;
  return (word >> ((offset & 2u) * 8u)) & 0xFFFFu;
}

void main() {
  const uint job = (uFirstJob + gl_WorkGroupID.z / uGroupsZ) * 12u;
  const uint slotWord = jobWords[job];
  const uvec3 widths = uvec3(jobWords[job + 1u], jobWords[job + 2u], jobWords[job + 3u]);
  const uvec2 offsets = uvec2(jobWords[job + 4u], jobWords[job + 5u]);
  const ivec3 origin = ivec3(jobWords[job + 6u], jobWords[job + 7u], jobWords[job + 8u]);
  const uvec3 voxel =
      uvec3(gl_WorkGroupID.xy, gl_WorkGroupID.z % uGroupsZ) * 8u + gl_LocalInvocationID;
  if (any(greaterThanEqual(voxel, uExtent))) return;  // outside the brick
  const uvec3 block = voxel / 4u;
  const uvec3 local = voxel % 4u;
  const uint n = (block.z * uBlocks.y + block.y) * uBlocks.x + block.x;
  const float base = uintBitsToFloat(poolWords[slotWord]);
  const float step = uintBitsToFloat(poolWords[slotWord + 1u]);
  const float lo = uintBitsToFloat(poolWords[slotWord + 2u]);
  const float hi = uintBitsToFloat(poolWords[slotWord + 3u]);
  const uint q = bodyUnsigned(slotWord, n * widths.x, widths.x);
  const uint i8 = bodyUnsigned(slotWord, offsets.x + n * widths.y, widths.y);
  const uint i64 = bodyUnsigned(slotWord, offsets.y + n * widths.z, widths.z);
  const uint v = (local.z * 4u + local.y) * 4u + local.x;
  const uint octant = (local.z / 2u) * 4u + (local.y / 2u) * 2u + local.x / 2u;

  precise float mean = base + float(q) * step;
  precise float value = (mean + codebook[i8 * 8u + octant]) + codebook[uCb64Offset + i64 * 64u + v];
  // Integer stores: every term is small and finite, so value is too.
  value = max(lo, min(hi, value));
  precise float magnitude = abs(value);
  precise float whole = floor(magnitude);
  if (magnitude - whole >= 0.5) whole += 1.0;  // exact: magnitude < 2^24
  const ivec3 texel = origin + ivec3(voxel);
#if VS_VOXEL_TYPE == 2
  imageStore(uSlot, texel, ivec4(value < 0.0 ? -int(whole) : int(whole)));
#else
  imageStore(uSlot, texel, uvec4(uint(whole)));
#endif
}
