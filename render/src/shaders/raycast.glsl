// Bricked, multi-resolution ray caster (course notes ch. 5 "Introduction to Ray
// Casting", ch. 6 "Ray Casting in Uniform Grids"), one ray per pixel; shared by
// the fragment (raycast.frag.glsl) and compute (raycast.comp.glsl) entry
// points. The renderer prepends "#version" and the variant's defines:
//   VS_MODE        0: DVR, 1: MIP, 2: first-hit isosurface, 3: slice (one sample
//                  per pixel on the plane through uPlanePoint normal to uForward)
//   VS_SHADING     1: Blinn-Phong with on-the-fly gradients (DVR; iso always shades)
//   VS_NAN_VOXELS  1: the store may hold NaN (f32): NaN and infinite samples are skipped
//   VS_GRADIENTS   1: gradients from the pre-computed atlas uGradients; 2: from
//                  the G, B, A channels of an RGBA8 atlas (u8 stores: value in R)
//   VS_PREINTEGRATION 1: DVR classifies each segment between consecutive samples
//                  by the pre-integrated table of its level (uPreint, ch. 22)
//   VS_ADAPTIVE    1: DVR steps through each sub-block by its own stride of 2^k
//                  grid steps (the step buffer, adaptive_sampling.h; ch. 20)
//   VS_JITTER      1: jittered ray starts (uJitterFrame seeds the hash)
//
// Cost model (llvmpipe, which runs 8 rays in SIMD lanes, and a GPU's warp
// alike): both sides of every branch run under a lane mask and every loop body
// runs at least once per entry, whatever the lanes want. So the sample loops
// hold only what every sample needs: whole steps composited without a pow
// (opacity correction `kWhole`); a pass's one partial sample is corrected
// before its loop, the sample the volume exit cuts short once per ray after
// the traversal; empty nodes are leapt in a loop of their own, and a pass
// samples a run of visible sub-blocks, not one (render/README.md, "cast").
//
// Traversal: `lookup` (an SSBO; measured no slower than an R32I 3D texture)
// has one cell per level-0 brick holding the index of the selected node
// covering it (or -1 where the frustum culled everything). A ray looks up the
// node at its current position, integrates the whole segment inside the
// node's box, and continues at the box exit; nodes marked empty are leapt
// over whole, and inside a node so is every
// sub-block whose value range is invisible (ch. 6 "Empty-Space Skipping",
// ch. 50.2). Samples come from the node's brick slot in the atlas with
// hardware trilinear filtering; the apron makes brick borders seamless
// (ch. 46, fig. 46.2).
//
// Sampling: samples lie on one regular grid per ray, t = tGrid + (j + 1/2) h,
// each standing for the interval of length h around it, so intervals tile the
// ray whatever the node boundaries. The step h is tied to the level of the
// brick sampled (h = stepFactor * 2^L voxels); where it changes the grid is
// rebased at the end of the last interval, so the tiling stays gap-free.
// Leaping an empty region skips exactly the grid samples inside it. Because h
// is constant per level, the opacity correction of ch. 20,
// a' = 1 - (1 - a)^(h / dx0), is baked into one classification table per
// level (tfTable: premultiplied colour and corrected opacity): no pow per
// sample. Front-to-back compositing (eq. 5.1) with early ray termination
// (ch. 50.3), completed: the transmittance left when the opacity passes uErt
// takes the colour of the sample that passed it, an estimate of the unsampled
// rest of the ray instead of nothing (render/README.md, "cast").
//
// Pre-integration (VS_PREINTEGRATION, ch. 22): a sample composites the
// segment from the previous sample to it, looked up by (s_front, s_back) in
// its level's table (one layer per level: the step is fixed per level, so a
// table per step length is exact where a length axis would interpolate). A
// run of samples starts (ray entry, after a leap, after a node the ray
// crossed without a sample) with one extra fetch where its first segment
// begins: h back, but not before the volume entry or the end of a leapt
// (invisible) region; the last segment ends at the volume exit. Segments of another length d than the
// table's h (entry, exit, a level change, jitter) are opacity-corrected by
// d / h (ch. 20), exact for a constant scalar.
//
// Adaptive sampling (VS_ADAPTIVE, ch. 20): each visible sub-block of a node
// has a stride of 2^k grid steps (k from the step buffer, computed on the CPU
// from the data's variation in the sub-block and the transfer function's over
// its value range). One sample stands for up to that many consecutive grid
// intervals, never past the sub-block's end (nor the volume exit's cut-short
// interval): it is taken at their middle and opacity-corrected to their
// length, a' = 1 - (1 - a)^k (the table's a is for one step h). The grid
// itself is unchanged, so leaps, level changes and sub-block boundaries stay
// where they were and intervals still tile the ray; a stride of 1 takes
// exactly the fixed-step samples. With pre-integration a sample ends a segment
// of up to k steps from the previous one, looked up in the level's table (for
// one step h) by its end values and opacity-corrected by its length as any
// segment of another length: exact where the scalar or the transfer function
// is constant over it, which is what a long stride is chosen for. The
// jittered first sample of a ray stays a single one.
//
// Jitter (VS_JITTER, ch. 20 "stochastic jittering"): the grid starts at t0 + j h
// with j in [0, 1) hashed from the pixel and uJitterFrame instead of t0 + h/2;
// the first sample stands for [t0, t0 + (j + 1/2) h] so the integrated length
// stays t1 - t0. Samples stay inside [t0, t1] and on the grid that leaps keep.

uniform vec2 uViewport;
uniform vec3 uEye;
uniform vec3 uForward;
uniform vec3 uRight;  // scaled to the half width of the image plane
uniform vec3 uUp;     // scaled to the half height
uniform bool uOrtho;
uniform vec3 uBoxLo;
uniform vec3 uBoxHi;
uniform vec3 uCellSize;  // world size of one lookup cell (one level-0 brick)
uniform vec3 uInvCellSize;
uniform ivec3 uCellCount;
uniform float uEpsilon;  // world-space nudge past a box face
uniform float uErt;      // early ray termination threshold (>= 1: off)
uniform vec2 uTfMap;     // texel value -> normalised tf position: v * x + y
uniform float uTfResolution;
uniform int uTfTableSize;     // entries per level in uTfTable
uniform vec3 uAtlasSize;      // atlas texels per axis
uniform vec3 uLevel0Scale;    // world -> normalised atlas scale of a level-0 brick
uniform float uLevel0Step;    // the ray step h at level 0 (world)
uniform float uSubBlockEdge;  // sub-block edge, in texels of the sampled level
uniform int uSubBlockCount;   // sub-blocks per brick axis
uniform uvec2 uAllSubBlocks;  // the mask with every sub-block set (SubBlockGrid::all)
uniform bool uSkipSubBlocks;  // leap sub-blocks whose range is invisible
uniform float uIso;           // iso mode: the iso value, normalised tf position
uniform vec4 uIsoColour;      // iso mode: the surface colour (tf at the iso value)
uniform vec4 uLighting;       // ambient, diffuse, specular, specular power
uniform uint uJitterFrame;    // VS_JITTER: the hash's frame index
#if VS_PREINTEGRATION
uniform float uPreintSize;  // entries per table axis
uniform bool uPreintDiagonal;  // near the table's diagonal, the fine 1D table (tiny steps)
#endif
#if VS_MODE == 3
uniform vec3 uPlanePoint;  // slice mode: the plane through it, normal uForward
#endif

layout(binding = 0) uniform sampler3D uAtlas;
layout(binding = 2) uniform sampler1D uTf;
#if VS_GRADIENTS == 1
layout(binding = 4) uniform sampler3D uGradients;  // pre-computed unit directions, world space
#endif
#if VS_PREINTEGRATION
// Layer L: segments of level L's step; texel (f, b) = s_front f/(N-1), s_back
// b/(N-1); premultiplied colour and opacity.
layout(binding = 5) uniform sampler2DArray uPreint;
#endif

// A node in four words; its box and atlas placement follow from a lookup cell
// it covers (nodeBox, nodeAtlas). The traversal reads `levels` of every node
// it meets, the rest only of a node it samples. (llvmpipe loads an SSBO word
// per lane in a scalar loop: measured 1.02x faster than a 16-word record of
// boxes and offsets, with the same images.)
struct Node {
  uint levels;  // bits 0-4: the node's level (its box: the 2^level-aligned block
                // of lookup cells around any it covers); bits 5-9: the level of
                // the brick sampled (its step, scale and table), 31: empty
  uint slot;    // the brick's atlas slot, x | y << 10 | z << 20 (slot grid coordinates)
  uint maskLo;  // bit s (x fastest over the sub-blocks) set = something visible there
  uint maskHi;
};
uniform int uBrickEdge;  // interior voxels per brick axis
uniform int uSlotEdge;   // atlas texels per slot axis (interior + aprons)
uniform int uApron;      // apron texels per side
layout(std430, binding = 0) readonly buffer NodeBuffer { Node nodes[]; };
layout(std430, binding = 1) buffer CounterBuffer {
  uint samples;
  uint rays;
};
layout(std430, binding = 2) readonly buffer TfTable { vec4 tfTable[]; };
// One cell per level-0 brick (x fastest): the index of the node covering it,
// or -1 where the frustum culled everything.
layout(std430, binding = 3) readonly buffer Lookup { int lookup[]; };
#if VS_ADAPTIVE
// Per node (parallel to nodes): sub-block s's stride exponent k (stride 2^k
// grid steps) in bits 2 (s % 16) .. 2 (s % 16) + 1 of word s / 16.
layout(std430, binding = 4) readonly buffer StepBuffer { uvec4 steps[]; };
#endif

// The atlas, trilinearly filtered by the texture unit at normalised position
// qa. (Measured on llvmpipe: two bilinear lookups in a 2D array texture and a
// mix are 1.13x slower than one 3D lookup.)
float voxelAt(vec3 qa) {
  return textureLod(uAtlas, qa, 0.0).r;
}

// Parameter where the ray leaves the box [lo, hi] it is inside; axes the ray
// does not move along never end it (rays exactly on a brick face stay there).
float exitT(vec3 o, vec3 d, vec3 invD, vec3 lo, vec3 hi) {
  vec3 t = mix((lo - o) * invD, (hi - o) * invD, greaterThan(d, vec3(0.0)));
  t = mix(t, vec3(1e30), equal(d, vec3(0.0)));
  return min(t.x, min(t.y, t.z));
}

float entryT(vec3 o, vec3 d, vec3 invD, vec3 lo, vec3 hi) {
  vec3 t = mix((hi - o) * invD, (lo - o) * invD, greaterThan(d, vec3(0.0)));
  t = mix(t, vec3(-1e30), equal(d, vec3(0.0)));
  return max(t.x, max(t.y, t.z));
}

// A sample that is skipped (f32 stores): NaN, or infinite, since the texture
// unit's filtering of an infinite texel (a + w (b - a)) gives NaN as often as
// infinity; the reference renderer skips both too.
bool nonFinite(float v) {
  return isnan(v) || isinf(v);
}

// The transfer function at normalised position s, linearly interpolated (not
// premultiplied, opacity per reference step).
vec4 classify(float s) {
  return textureLod(uTf, (clamp(s, 0.0, 1.0) * (uTfResolution - 1.0) + 0.5) / uTfResolution, 0.0);
}

// The first grid sample at or after te, from the next sample ts.
float leap(float ts, float h, float te) {
  return ts < te ? ts + ceil((te - ts) / h) * h : ts;
}

const uint kEmptyLevel = 31u;

// The level of the brick a node's `levels` word samples (-1: empty).
float sampledLevel(uint levels) {
  const uint s = (levels >> 5u) & 31u;
  return s == kEmptyLevel ? -1.0 : float(s);
}

// The world box of the node covering lookup cell `cell`, from its `levels`.
struct Box {
  vec3 lo;
  vec3 hi;
};
Box nodeBox(uint levels, ivec3 cell) {
  const int level = int(levels & 31u);
  const vec3 lo = uBoxLo + vec3((cell >> level) << level) * uCellSize;
  return Box(lo, min(lo + uCellSize * float(1 << level), uBoxHi));
}

// Where a sampled node's brick lies in the atlas: the slot's interior origin
// (texels) and the world -> normalised atlas offset (p * uLevel0Scale *
// 2^-level + offset), from its slot word and a lookup cell it covers.
struct Placement {
  vec3 interior;
  vec3 offset;
};
Placement nodeAtlas(uint slot, ivec3 cell, int level) {
  const ivec3 slotAt = ivec3(uvec3(slot, slot >> 10u, slot >> 20u) & 1023u);
  const vec3 interior = vec3(slotAt * uSlotEdge + uApron);
  return Placement(interior, (interior - vec3((cell >> level) * uBrickEdge)) / uAtlasSize);
}

// Whether sub-block `bit` of a node (its masks) holds something visible.
bool visibleIn(uvec2 mask, int bit) {
  return (((bit < 32 ? mask.x : mask.y) >> uint(bit & 31)) & 1u) != 0u;
}

// The sub-block of a node that the ray is in at tp (clamped to t1): its bit in
// the node's mask and where the ray leaves it (tLimit where that is at or past
// t1). ot, dtx: the ray in texels from the slot's interior origin.
struct SubBlockHit {
  int bit;
  float tEnd;
};

SubBlockHit subBlockAt(float tp, float t1, float tLimit, vec3 ot, vec3 dtx, vec3 invDtx,
                       float invEdge) {
  const vec3 texel = ot + dtx * min(tp, t1);
  const ivec3 sub = clamp(ivec3(floor(texel * invEdge)), ivec3(0), ivec3(uSubBlockCount - 1));
  const vec3 subLo = vec3(sub) * uSubBlockEdge;
  const float tExit = exitT(ot, dtx, invDtx, subLo, subLo + vec3(uSubBlockEdge));
  return SubBlockHit((sub.z * uSubBlockCount + sub.y) * uSubBlockCount + sub.x,
                     tExit >= t1 ? tLimit : min(tLimit, tExit));
}

// World-space gradient direction (unnormalised) at atlas position qa, by the
// four-tap tetrahedral difference sum_i v_i f(qa + v_i / 2 texel) (sum v_i v_i^T
// = 4 I); half-texel offsets keep the taps inside a one-voxel apron. `texelWorld`
// converts a per-texel difference into a per-world-unit one.
// A packed texel's gradient direction (stored as 128 + 127 g, in unorm).
vec3 unpackGradient(vec3 gba) {
  return gba * (255.0 / 127.0) - 128.0 / 127.0;
}

vec3 gradient(vec3 qa, vec3 texelWorld) {
#if VS_GRADIENTS == 1
  // Interpolated unit directions (lighting() normalises again).
  return textureLod(uGradients, qa, 0.0).xyz;
#elif VS_GRADIENTS == 2
  return unpackGradient(textureLod(uAtlas, qa, 0.0).gba);
#else
  const vec3 e = 0.5 / uAtlasSize;
  return vec3(voxelAt(qa + vec3(e.x, 0, 0)) - voxelAt(qa - vec3(e.x, 0, 0)),
              voxelAt(qa + vec3(0, e.y, 0)) - voxelAt(qa - vec3(0, e.y, 0)),
              voxelAt(qa + vec3(0, 0, e.z)) - voxelAt(qa - vec3(0, 0, e.z))) *
         texelWorld;
#endif
}

// Blinn-Phong with a headlight (light along -ray direction), two-sided as in
// VTK: returns (diffuse factor on the colour, specular term). A zero gradient
// gets ambient only.
vec2 lighting(vec3 g, vec3 d) {
  const float len = length(g);
  if (!(len > 0.0) || isinf(len)) return vec2(uLighting.x, 0.0);
  const vec3 n = g / len;
  const float ndl = abs(dot(n, d));  // light and half vector both along -d
  return vec2(uLighting.x + uLighting.y * ndl, uLighting.z * pow(ndl, uLighting.w));
}

const bool kJitter = VS_JITTER != 0;  // hash the grid origin per pixel (else t0 + h/2)

// How takeSample corrects a sample's opacity for the `fraction` of a step h it
// stands for: kWhole, not at all (the fraction is 1: the table's opacity is
// for h); kStride, an integer fraction 1..8 by squaring; kPartial, any
// fraction by a pow. The caller's argument is a literal, so each call site
// compiles to its own case.
const int kWhole = 0;
const int kStride = 1;
const int kPartial = 2;

// The opacity of a sample standing for `fraction` steps, c.a being that of
// one step: c * (1 - (1 - a)^fraction) / a.
vec4 correctOpacity(vec4 c, float fraction, int correction) {
  if (correction == kWhole || fraction == 1.0 || !(c.a > 0.0)) return c;
  const float t = max(1.0 - c.a, 0.0);
  float tk;
  if (correction == kStride) {
    const int k = int(fraction + 0.5);
    const float t2 = t * t;
    const float t4 = t2 * t2;
    tk = ((k & 1) != 0 ? t : 1.0) * ((k & 2) != 0 ? t2 : 1.0) * ((k & 4) != 0 ? t4 : 1.0) *
         ((k & 8) != 0 ? t4 * t4 : 1.0);
  } else {
    tk = pow(t, fraction);
  }
  return c * ((1.0 - tk) / c.a);
}

// Per-ray state (invocation-private).
vec4 gAcc;    // premultiplied colour and opacity so far
vec4 gLast;   // the last sample's premultiplied colour and opacity
uint gCount;  // samples taken
// The ray's last sample, which the volume exit cuts short: takeSample's
// arguments, taken after the traversal (fraction > 0: pending).
struct ExitSample {
  float t;
  float fraction;
  int tfBase;
  vec3 texelWorld;
  vec3 oa;  // the ray in the node's atlas coordinates
  vec3 da;
};
ExitSample gExit;
const float kRayDone = 1e30;  // ts once the exit sample is recorded: no sample follows
#if VS_PREINTEGRATION && VS_MODE == 0
float gSegS;  // normalised tf position where the next segment starts
float gSegT;  // ... and its ray parameter (-1e30: no run, fetch one)
float gSegFloor;  // the end of the last leapt (invisible) region: no run starts before
bool gSegSkip;    // the segment's front is a skipped (non-finite) sample: it draws nothing
#endif

// A hash of the pixel and frame index to [0, 1) (PCG-style integer mixing).
float jitterOffset(vec2 pixel) {
  uint h = uint(pixel.x) * 1973u + uint(pixel.y) * 9277u + uJitterFrame * 26699u;
  h = h * 747796405u + 2891336453u;
  h = ((h >> ((h >> 28u) + 4u)) ^ h) * 277803737u;
  h = (h >> 22u) ^ h;
  return float(h >> 8u) * (1.0 / 16777216.0);
}
#if VS_MODE == 1
float gMaxS;
bool gSampled;
#elif VS_MODE == 2
float gPrevS;  // the previous sample (-1e30: none, or below the iso value)
float gPrevT;
#endif

// Moves the next sample ts past an invisible sub-block that the ray leaves at
// tEnd (at least past ts, which lies in it: rounding can put the exit at or
// before it).
void leapInvisible(inout float ts, float h, float tEnd, float t1) {
  ts = max(leap(ts, h, tEnd), ts + h);
#if VS_MODE == 2
  gPrevS = -1e30;  // an invisible block lies wholly below the iso value
#endif
#if VS_PREINTEGRATION && VS_MODE == 0
  gSegFloor = min(tEnd, t1);
#endif
}

// The stride (grid steps per sample) of sub-block `bit` by the node's steps
// (2 bits per sub-block: the log2 of the stride).
int strideOf(uvec4 nodeSteps, int bit) {
  return 1 << int((nodeSteps[bit >> 4] >> uint(2 * (bit & 15))) & 3u);
}

// Grid steps k in the group of `stride` steps that starts at ts: the stride,
// or, for the group that tFull cuts short, its grid samples before tFull (1
// to stride).
float groupSteps(float ts, float h, float tFull, int stride) {
  if (ts < tFull - float(stride - 1) * h) return float(stride);
  float r = clamp(ceil((tFull - ts) / h), 1.0, float(stride));
  if (r > 1.0 && ts + (r - 1.0) * h >= tFull) r -= 1.0;
  return r;
}

// Leaps the invisible sub-blocks ahead of the next sample ts, then returns the
// end of the run of consecutive visible ones there (-1e30: none before
// tLimit). A sub-block counts by the first grid sample in it, as when each is
// sampled on its own: the samples are the same. With adaptive sampling the
// run also ends where the stride changes, and `stride` is the run's
// (nodeSteps: the node's strides; unused without).
float visibleRun(inout float ts, inout int stride, float h, float t1, float tLimit, vec3 ot,
                 vec3 dtx, vec3 invDtx, float invEdge, uvec2 mask, uvec4 nodeSteps) {
  float tEnd = -1e30;
  for (int k = 0; k < 4 * uSubBlockCount + 8; ++k) {
    const float tp = tEnd > -1e29 ? leap(ts, h, tEnd) : ts;
    if (!(tp < tLimit)) break;
    const SubBlockHit b = subBlockAt(tp, t1, tLimit, ot, dtx, invDtx, invEdge);
    if (visibleIn(mask, b.bit)) {
#if VS_ADAPTIVE
      const int s = strideOf(nodeSteps, b.bit);
      if (tEnd > -1e29 && s != stride) break;  // the run ends at the stride change
      stride = s;
#endif
      tEnd = max(b.tEnd, tp + 0.5 * h);  // at least this sample
    } else if (tEnd > -1e29) {
      break;  // the run ends
    } else {
      leapInvisible(ts, h, b.tEnd, t1);
    }
  }
  return tEnd;
}

// Takes the sample at ray parameter tq (atlas position qa) that stands for
// `fraction` of a step h (other than 1 for the sample the volume exit cuts
// short, a jittered first sample, a pre-integrated run's first segment or an
// adaptive stride), opacity-corrected by `correction`; returns true when the
// ray is finished (ERT, or the iso surface hit, which sets the opacity to 1).
bool takeSample(vec3 qa, float tq, float fraction, int tfBase, vec3 texelWorld, vec3 oa, vec3 da,
                vec3 d, int correction) {
#if VS_GRADIENTS == 2
  const vec4 texel = textureLod(uAtlas, qa, 0.0);  // value and gradient in one fetch
  const float v = texel.r;
#else
  const float v = voxelAt(qa);
#endif
  ++gCount;
#if VS_NAN_VOXELS
  if (nonFinite(v)) {
#if VS_PREINTEGRATION && VS_MODE == 0
    // Neither segment that touches a skipped sample draws (as the reference).
    gSegSkip = true;
    gSegT = tq;
#endif
    return false;
  }
#endif
  const float s = v * uTfMap.x + uTfMap.y;
#if VS_MODE == 1
  gMaxS = max(gMaxS, s);
  gSampled = true;
  return false;
#elif VS_MODE == 2
  if (s >= uIso && gPrevS < uIso) {
    // The crossing, linearly interpolated between the samples, shaded.
    const float w = gPrevS > -1e29 ? (uIso - gPrevS) / (s - gPrevS) : 1.0;
    const float th = mix(gPrevT, tq, w);
    const vec2 l = lighting(gradient(oa + da * th, texelWorld), d);
    gAcc = vec4(uIsoColour.rgb * l.x + vec3(l.y), 1.0);
    return true;
  }
  gPrevS = s;
  gPrevT = tq;
  return false;
#else
#if VS_PREINTEGRATION
  // The segment [gSegT, tq] of length fraction * h (the caller's fraction is
  // that length here), by its level's table.
  // Within one table cell of the diagonal, the fine 1D table at the segment's
  // mean value instead: the same integral to first order in s_back - s_front,
  // and 4096 entries against the 2D table's bilinear cell (which blurs a
  // transfer function's edge, the error that dominates at tiny steps). Only
  // below a half-voxel step (uPreintDiagonal): at 0.5 and 1 voxel the images
  // are the same within 0.1 dB without it, and its per-pixel branch cost 10%
  // of the frame on llvmpipe (the SIMD lanes run both sides).
  const float sc = clamp(s, 0.0, 1.0);
  if (gSegSkip) {
    gSegSkip = false;
    gSegS = sc;
    gSegT = tq;
    return false;
  }
  vec4 c;
  if (uPreintDiagonal && abs(sc - gSegS) * (uPreintSize - 1.0) < 1.0) {
    const float sm = 0.5 * (sc + gSegS);
    c = tfTable[tfBase + clamp(int(sm * float(uTfTableSize - 1) + 0.5), 0, uTfTableSize - 1)];
  } else {
    c = textureLod(uPreint,
                   vec3((vec2(gSegS, sc) * (uPreintSize - 1.0) + 0.5) / uPreintSize,
                        float(tfBase / uTfTableSize)),
                   0.0);
  }
  gSegS = sc;
  gSegT = tq;
  if (abs(fraction - 1.0) > 1e-3) c = correctOpacity(c, fraction, correction);
#else
  // Nearest entry of the fine table (4096 entries: within 1/8190 of the
  // interpolated transfer function).
  const int i = clamp(int(s * float(uTfTableSize - 1) + 0.5), 0, uTfTableSize - 1);
  vec4 c = correctOpacity(tfTable[tfBase + i], fraction, correction);
#endif
#if VS_SHADING
  if (c.a > 0.0) {
#if VS_GRADIENTS == 2
    const vec2 l = lighting(unpackGradient(texel.gba), d);
#else
    const vec2 l = lighting(gradient(qa, texelWorld), d);
#endif
    gLast = vec4(c.rgb * l.x + vec3(l.y * c.a), c.a);
    gAcc += (1.0 - gAcc.a) * gLast;
  }
#else
  gAcc += (1.0 - gAcc.a) * c;
  gLast = c;
#endif
  return gAcc.a >= uErt;
#endif
}

#if VS_MODE == 3
// Slice mode: the transfer function's colour (not weighted by its opacity) of
// the value where the ray meets the plane, opaque; transparent where the ray
// meets the plane outside the volume (or behind the eye, or never).
vec4 slice(vec3 o, vec3 d) {
  const float dn = dot(d, uForward);
  if (!(abs(dn) > 0.0)) return vec4(0.0);
  const float t = dot(uPlanePoint - o, uForward) / dn;
  if (t < 0.0) return vec4(0.0);
  const vec3 p = o + d * t;
  if (any(lessThan(p, uBoxLo)) || any(greaterThan(p, uBoxHi))) return vec4(0.0);
  atomicAdd(rays, 1u);
  atomicAdd(samples, 1u);
  const ivec3 cell = clamp(ivec3(floor((p - uBoxLo) * uInvCellSize)), ivec3(0), uCellCount - 1);
  const int index = lookup[(cell.z * uCellCount.y + cell.y) * uCellCount.x + cell.x];
  if (index < 0) return vec4(0.0, 0.0, 0.0, 1.0);  // (the selection keeps every node the plane cuts)
  const float level = sampledLevel(nodes[index].levels);
  if (level < 0.0) return vec4(0.0, 0.0, 0.0, 1.0);
  const vec3 offset = nodeAtlas(nodes[index].slot, cell, int(level)).offset;
  const float v = voxelAt(p * (uLevel0Scale / exp2(level)) + offset);
#if VS_NAN_VOXELS
  if (nonFinite(v)) return vec4(0.0, 0.0, 0.0, 1.0);
#endif
  return vec4(classify(v * uTfMap.x + uTfMap.y).rgb, 1.0);
}
#endif

vec4 castRay(vec2 pixel) {
  // Same ray setup as CameraFrame::ray (pixel centres; pixel.y counts from the
  // bottom, the image is flipped on read-back).
  const vec2 ndc = 2.0 * pixel / uViewport - 1.0;
  vec3 o, d;
  if (uOrtho) {
    o = uEye + uRight * ndc.x + uUp * ndc.y;
    d = uForward;
  } else {
    o = uEye;
    d = normalize(uForward + uRight * ndc.x + uUp * ndc.y);
  }
#if VS_MODE == 3
  return slice(o, d);
#endif
  const vec3 invD = mix(1.0 / d, vec3(0.0), equal(d, vec3(0.0)));

  // Rays outside a slab they do not move along miss the volume.
  const bvec3 outside = bvec3(ivec3(lessThan(o, uBoxLo)) | ivec3(greaterThan(o, uBoxHi)));
  const bool parallelMiss = any(bvec3(ivec3(equal(d, vec3(0.0))) & ivec3(outside)));
  const float t1 = exitT(o, d, invD, uBoxLo, uBoxHi);
  const float t0 = max(entryT(o, d, invD, uBoxLo, uBoxHi), 0.0);
  gAcc = vec4(0.0);
  gLast = vec4(0.0);
  gExit.fraction = 0.0;
  if (parallelMiss || !(t1 > t0)) return gAcc;
  atomicAdd(rays, 1u);
  gCount = 0u;
#if VS_MODE == 1
  gMaxS = -1e30;
  gSampled = false;
#elif VS_MODE == 2
  gPrevS = -1e30;  // rays start outside the surface
  gPrevT = t0;
#endif

  float h = 0.0;  // the current step (0 until the first node)
  float ts = t0;  // the next grid sample
  float t = t0;   // where the current node segment starts
  const float jitter = kJitter ? jitterOffset(pixel) : 0.5;  // grid origin, in steps
  // Where the last node's sampling may stop: half a step past the exit (the
  // cut-short interval's sample), a whole step with jitter (a ray shorter than
  // its first offset still gets its one sample).
  const float tail = kJitter ? 1.0 : 0.5;
#if VS_PREINTEGRATION && VS_MODE == 0
  gSegT = -1e30;
  gSegFloor = t0;
  gSegSkip = false;
#endif
  // Nested loops (node -> sub-block -> samples). (One flat loop, an iteration
  // being one sample or one traversal step, measured 2.8x slower on llvmpipe:
  // every iteration paid for both branches.)
  // A ray crosses at most cx + cy + cz lookup cells and every iteration leaves
  // at least one; the bound only stops a ray that cannot advance. (A fixed
  // 65536 here made llvmpipe run every SIMD group holding one such ray for
  // 65536 iterations: frames took seconds.)
  const int maxIterations = 2 * (uCellCount.x + uCellCount.y + uCellCount.z) + 8;
  int guard = 0;
  while (guard < maxIterations && t < t1 && gAcc.a < uErt) {
    // Culled cells and empty nodes are leapt in a loop of their own, up to
    // the next node to sample: they cost no pass of the sampling loops.
    int nodeIndex = -1;
    ivec3 nodeCell;  // the lookup cell where the ray met it
    float level = -1.0;  // the level it samples
    float tNext = t1;
    for (; guard < maxIterations && t < t1; ++guard) {
      const vec3 p = o + d * (t + uEpsilon);
      const ivec3 cell =
          clamp(ivec3(floor((p - uBoxLo) * uInvCellSize)), ivec3(0), uCellCount - 1);
      const int index = lookup[(cell.z * uCellCount.y + cell.y) * uCellCount.x + cell.x];
      if (index < 0) {
        const vec3 cellLo = uBoxLo + vec3(cell) * uCellSize;
        tNext = exitT(o, d, invD, cellLo, cellLo + uCellSize);
        if (h > 0.0) ts = leap(ts, h, tNext);
      } else {
        const uint levels = nodes[index].levels;
        nodeIndex = index;
        nodeCell = cell;
        level = sampledLevel(levels);
        const Box box = nodeBox(levels, cell);
        tNext = min(exitT(o, d, invD, box.lo, box.hi), t1);
        // (Re)base the grid at the end of the last interval for this node's
        // step (an empty node's is level 0's).
        const float hn = uLevel0Step * exp2(max(level, 0.0));
        if (h == 0.0) {
          // The grid starts at the volume entry (a ray whose whole path
          // through the volume is shorter than a step still gets its one,
          // shortened, sample: see tLimit).
          ts = leap(t0 + jitter * hn, hn, t);
        } else if (hn != h) {
          ts += 0.5 * (hn - h);
        }
        h = hn;
        if (level >= 0.0) break;  // sampled below
        ts = leap(ts, h, tNext);
      }
#if VS_MODE == 2
      gPrevS = -1e30;
#endif
#if VS_PREINTEGRATION && VS_MODE == 0
      gSegFloor = tNext;
#endif
      // Always advance, by more than one ulp of t: at large t, t + uEpsilon == t.
      t = max(tNext, t + max(uEpsilon, abs(t) * 1e-6));
    }
    if (!(guard < maxIterations && t < t1)) break;
    ++guard;
    const float levelScale = exp2(level);
    // The last node also takes the sample whose interval the volume exit cuts
    // short (its midpoint lies past t1).
    const float tLimit = tNext >= t1 ? t1 + tail * h : tNext;
    if (ts < tLimit) {
      const int tfBase = int(level) * uTfTableSize;
      const Placement place = nodeAtlas(nodes[nodeIndex].slot, nodeCell, int(level));
      const uvec2 mask = uvec2(nodes[nodeIndex].maskLo, nodes[nodeIndex].maskHi);
      // The ray in normalised atlas coordinates of this node's slot.
      const vec3 scale = uLevel0Scale / levelScale;
      const vec3 oa = o * scale + place.offset;
      const vec3 da = d * scale;
      const vec3 texelWorld = scale * uAtlasSize;
      // ... and in atlas texels, relative to the slot's interior origin, for
      // the sub-block walk.
      const vec3 ot = oa * uAtlasSize - place.interior;
      const vec3 dtx = d * texelWorld;
      const vec3 invDtx = mix(1.0 / dtx, vec3(0.0), equal(dtx, vec3(0.0)));
      const float invEdge = 1.0 / uSubBlockEdge;
#if VS_ADAPTIVE
      const uvec4 nodeSteps = steps[nodeIndex];
      const bool walkSubBlocks = true;  // the strides are per sub-block
#else
      const uvec4 nodeSteps = uvec4(0u);
      // (A node whose sub-blocks are all visible is one run.)
      const bool walkSubBlocks = uSkipSubBlocks && mask != uAllSubBlocks;
#endif
      // Sub-blocks along the segment: invisible ones are leapt (their
      // samples would all classify to zero opacity), the rest sampled: each
      // pass samples one run of consecutive visible ones (of one stride, with
      // adaptive sampling): a sample loop per run, not per sub-block, as
      // every loop body runs at least once on llvmpipe. A line crosses at
      // most 3n - 2 of n^3 sub-blocks; the bound only stops a ray that cannot
      // advance (every pass consumes a sample or a block).
      for (int block = 0; block < 4 * uSubBlockCount + 8 && ts < tLimit && gAcc.a < uErt;
           ++block) {
        float tEnd = tLimit;
        int stride = 1;  // grid steps per sample in this run (adaptive)
        if (walkSubBlocks) {
          tEnd = visibleRun(ts, stride, h, t1, tLimit, ot, dtx, invDtx, invEdge, mask, nodeSteps);
          if (tEnd <= -1e29) continue;  // nothing visible before tLimit
        }
#if VS_MODE == 2
        if (gPrevS <= -1e29 && ts - h > t0) {
          // After a leap, the sample before this one (in the leapt region) is
          // what the crossing interpolates from, as without leaping.
          const float v = voxelAt(oa + da * (ts - h));
          gPrevS = v * uTfMap.x + uTfMap.y;
          gPrevT = ts - h;
#if VS_NAN_VOXELS
          if (nonFinite(gPrevS)) gPrevS = -1e30;
#endif
        }
#endif
        // Samples before tFull stand for a whole step.
        const float tFull = min(tEnd, t1 - 0.5 * h);
        bool done = false;
#if VS_PREINTEGRATION && VS_MODE == 0
        if (ts < tEnd && !(gSegT > -1e29 && ts - gSegT <= 1.5 * h + uEpsilon)) {
          // A run starts: the segment begins h back, not before the volume
          // entry or the end of a leapt region (invisible). Its front value
          // is fetched there, or at this node's entry when that lies in an
          // earlier node the ray crossed without a sample (beyond the apron).
          gSegT = max(ts - h, gSegFloor);
          const float v = voxelAt(oa + da * max(gSegT, t));
          gSegSkip = nonFinite(v);
          gSegS = gSegSkip ? 0.0 : clamp(v * uTfMap.x + uTfMap.y, 0.0, 1.0);
        }
#if VS_ADAPTIVE
        // One sample per group of `stride` grid steps, at its last grid point,
        // standing for the group's k steps: k = stride, except for the group
        // that tFull cuts short (its grid points before tFull). The pass's
        // first segment may be of any length (a run's start, another level's
        // grid): opacity-corrected by its length. A stride of 1 is the
        // fixed-step loop exactly.
        if (ts < tFull) {
          const float k = groupSteps(ts, h, tFull, stride);
          const float tq = ts + (k - 1.0) * h;
          ts += k * h;
          done = takeSample(oa + da * tq, tq, (tq - gSegT) / h, tfBase, texelWorld, oa, da, d,
                            kPartial);
        }
        while (!done && ts < tFull) {
          const float k = groupSteps(ts, h, tFull, stride);
          const float tq = ts + (k - 1.0) * h;
          ts += k * h;
          done = takeSample(oa + da * tq, tq, k, tfBase, texelWorld, oa, da, d, kStride);
        }
#else
        // The pass's first segment may be shorter (a run's start) or of
        // another length (after another level's grid): opacity-corrected by
        // its length. The rest are whole steps.
        if (ts < tFull) {
          done = takeSample(oa + da * ts, ts, (ts - gSegT) / h, tfBase, texelWorld, oa, da, d,
                            kPartial);
          ts += h;
        }
        for (; !done && ts < tFull; ts += h) {
          if (takeSample(oa + da * ts, ts, 1.0, tfBase, texelWorld, oa, da, d, kWhole)) {
            done = true;
            break;
          }
        }
#endif
        if (!done && ts < tEnd) {
          // The last segment ends at the volume exit (just inside it).
          const float tq = max(t1 - uEpsilon, gSegT);
          gExit = ExitSample(tq, max((tq - gSegT) / h, 0.0), tfBase, texelWorld, oa, da);
          ts = kRayDone;
        }
#else
#if VS_ADAPTIVE
        // One sample per group of `stride` grid intervals, at its middle,
        // standing for the group's k steps: k = stride, except for the group
        // that tFull cuts short (its grid samples before tFull). The jittered
        // first sample of the ray stays a single one. A stride of 1 is the
        // fixed-step loop exactly.
#if VS_JITTER
        if (ts < tFull && ts - t0 < h) {
          // The ray's first sample also stands for [t0, ts - h/2].
          done = takeSample(oa + da * ts, ts, (ts - t0) / h + 0.5, tfBase, texelWorld, oa, da, d,
                            kPartial);
          ts += h;
        }
#endif
        while (!done && ts < tFull) {
          const float k = groupSteps(ts, h, tFull, stride);
          const float tq = ts + 0.5 * (k - 1.0) * h;
          ts += k * h;
          done = takeSample(oa + da * tq, tq, k, tfBase, texelWorld, oa, da, d, kStride);
        }
#else
#if VS_JITTER
        // The pass's first sample may be the ray's first, which also stands
        // for [t0, ts - h/2]: opacity-corrected by its length. The rest are
        // whole steps.
        if (ts < tFull) {
          done = takeSample(oa + da * ts, ts, ts - t0 < h ? (ts - t0) / h + 0.5 : 1.0, tfBase,
                            texelWorld, oa, da, d, kPartial);
          ts += h;
        }
#endif
        for (; !done && ts < tFull; ts += h) {
          if (takeSample(oa + da * ts, ts, 1.0, tfBase, texelWorld, oa, da, d, kWhole)) {
            done = true;
            break;
          }
        }
#endif
        if (!done && ts < tEnd) {
          // The last interval before the volume exit is cut short by it: its
          // sample moves to the middle of what is left and counts for less
          // (with jitter, the ray's first sample's interval starts at t0).
          const float start = kJitter && ts - t0 < h ? t0 : ts - 0.5 * h;
          const float tq = 0.5 * (start + t1);
          gExit = ExitSample(tq, max((t1 - start) / h, 0.0), tfBase, texelWorld, oa, da);
          ts = kRayDone;
        }
#endif
      }
    }
    // Always advance, by more than one ulp of t: at large t, t + uEpsilon == t.
    t = max(tNext, t + max(uEpsilon, abs(t) * 1e-6));
  }
  if (gExit.fraction > 0.0)
    takeSample(gExit.oa + gExit.da * gExit.t, gExit.t, gExit.fraction, gExit.tfBase,
               gExit.texelWorld, gExit.oa, gExit.da, d, kPartial);
  atomicAdd(samples, gCount);
#if VS_MODE == 0
  // Early ray termination's completion: the rest of the ray as opaque as
  // needed and of the last sample's colour.
  if (gAcc.a >= uErt && gLast.a > 0.0)
    gAcc = vec4(gAcc.rgb + (1.0 - gAcc.a) * gLast.rgb / gLast.a, 1.0);
#endif
#if VS_MODE == 1
  if (gSampled) {
    const vec4 c = classify(gMaxS);
    gAcc = vec4(c.rgb * c.a, c.a);
  }
#endif
  return gAcc;
}
