// Bricked, multi-resolution ray caster (course notes ch. 5 "Introduction to Ray
// Casting", ch. 6 "Ray Casting in Uniform Grids"), one ray per fragment.
//
// Traversal: uLookup is a 3D integer texture with one cell per level-0 brick;
// each cell holds the index of the selected node covering it (or -1 where the
// frustum culled everything). A ray looks up the node at its current position,
// integrates the whole segment inside the node's box, and continues at the box
// exit; nodes marked empty are leapt over whole (ch. 6 "Empty-Space Skipping",
// ch. 50.2). Inside a node, samples come from the node's brick slot in the
// atlas with hardware trilinear filtering; the apron makes brick borders
// seamless (ch. 46, fig. 46.2). The step is tied to the level of the brick
// sampled, and opacities are corrected for it (ch. 20: a' = 1 - (1 - a)^(dx/dx0)).
// Front-to-back compositing (eq. 5.1) with early ray termination (ch. 50.3).
#version 450 core

layout(location = 0) out vec4 fragColor;

uniform vec2 uViewport;
uniform vec3 uEye;
uniform vec3 uForward;
uniform vec3 uRight;  // scaled to the half width of the image plane
uniform vec3 uUp;     // scaled to the half height
uniform bool uOrtho;
uniform vec3 uBoxLo;
uniform vec3 uBoxHi;
uniform vec3 uCellSize;  // world size of one lookup cell (one level-0 brick)
uniform ivec3 uCellCount;
uniform float uRefStep;  // dx0: the step the transfer function's opacities are for
uniform float uEpsilon;  // world-space nudge past a box face
uniform float uErt;      // early ray termination threshold (>= 1: off)
uniform int uMode;       // 0: dvr, 1: mip
uniform vec2 uTfMap;     // texel value -> normalised tf position: v * x + y
uniform float uTfResolution;

layout(binding = 0) uniform sampler3D uAtlas;
layout(binding = 1) uniform isampler3D uLookup;
layout(binding = 2) uniform sampler1D uTf;

struct Node {
  vec4 lo;      // xyz: world box min; w: 1 = drawn, 0 = empty
  vec4 hi;      // xyz: world box max; w: step length (world)
  vec4 scale;   // xyz: world -> normalised atlas coordinate scale
  vec4 offset;  // xyz: ... and offset
};
layout(std430, binding = 0) readonly buffer NodeBuffer { Node nodes[]; };
layout(std430, binding = 1) buffer CounterBuffer {
  uint samples;
  uint rays;
};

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

vec4 classify(float s) {
  return texture(uTf, (clamp(s, 0.0, 1.0) * (uTfResolution - 1.0) + 0.5) / uTfResolution);
}

void main() {
  // Same ray setup as CameraFrame::ray (pixel centres; gl_FragCoord.y counts
  // from the bottom, the image is flipped on read-back).
  const vec2 ndc = 2.0 * gl_FragCoord.xy / uViewport - 1.0;
  vec3 o, d;
  if (uOrtho) {
    o = uEye + uRight * ndc.x + uUp * ndc.y;
    d = uForward;
  } else {
    o = uEye;
    d = normalize(uForward + uRight * ndc.x + uUp * ndc.y);
  }
  const vec3 invD = mix(1.0 / d, vec3(0.0), equal(d, vec3(0.0)));

  // Rays outside a slab they do not move along miss the volume.
  const bvec3 outside = bvec3(ivec3(lessThan(o, uBoxLo)) | ivec3(greaterThan(o, uBoxHi)));
  const bool parallelMiss = any(bvec3(ivec3(equal(d, vec3(0.0))) & ivec3(outside)));
  const float t1 = exitT(o, d, invD, uBoxLo, uBoxHi);
  const float t0 = max(entryT(o, d, invD, uBoxLo, uBoxHi), 0.0);
  vec4 acc = vec4(0.0);
  if (parallelMiss || !(t1 > t0)) {
    fragColor = acc;
    return;
  }
  atomicAdd(rays, 1u);

  float maxS = -1e30;
  bool sampled = false;
  uint count = 0u;
  float t = t0;
  // A ray crosses at most cx + cy + cz lookup cells and every iteration leaves
  // at least one; the bound only stops a ray that cannot advance. (A fixed
  // 65536 here made llvmpipe run every SIMD group holding one such ray for
  // 65536 iterations: frames took seconds.)
  const int maxIterations = 2 * (uCellCount.x + uCellCount.y + uCellCount.z) + 8;
  for (int guard = 0; guard < maxIterations && t < t1 && acc.a < uErt; ++guard) {
    const vec3 p = o + d * (t + uEpsilon);
    const ivec3 cell = clamp(ivec3(floor((p - uBoxLo) / uCellSize)), ivec3(0), uCellCount - 1);
    const int index = texelFetch(uLookup, cell, 0).r;
    float tNext;
    if (index < 0) {
      const vec3 cellLo = uBoxLo + vec3(cell) * uCellSize;
      tNext = exitT(o, d, invD, cellLo, cellLo + uCellSize);
    } else {
      const Node node = nodes[index];
      tNext = min(exitT(o, d, invD, node.lo.xyz, node.hi.xyz), t1);
      const float len = tNext - t;
      if (node.lo.w > 0.5 && len > 0.0) {
        // Midpoint rule over the segment, with the step shrunk so that a whole
        // number of steps fits: no gap or overlap at brick boundaries.
        const float steps = max(1.0, ceil(len / node.hi.w));
        const float dt = len / steps;
        const float exponent = dt / uRefStep;
        for (float k = 0.0; k < steps; k += 1.0) {
          const vec3 q = o + d * (t + (k + 0.5) * dt);
          const float v = texture(uAtlas, q * node.scale.xyz + node.offset.xyz).r;
          ++count;
          if (isnan(v)) continue;
          const float s = v * uTfMap.x + uTfMap.y;
          if (uMode == 1) {
            maxS = max(maxS, s);
            sampled = true;
            continue;
          }
          const vec4 c = classify(s);
          const float alpha = 1.0 - pow(1.0 - c.a, exponent);
          acc.rgb += (1.0 - acc.a) * alpha * c.rgb;
          acc.a += (1.0 - acc.a) * alpha;
          if (acc.a >= uErt) break;
        }
      }
    }
    // Always advance, by more than one ulp of t: at large t, t + uEpsilon == t.
    t = max(tNext, t + max(uEpsilon, abs(t) * 1e-6));
  }
  atomicAdd(samples, count);
  if (uMode == 1) {
    if (sampled) {
      const vec4 c = classify(maxS);
      acc = vec4(c.rgb * c.a, c.a);
    } else {
      acc = vec4(0.0);
    }
  }
  fragColor = acc;
}
