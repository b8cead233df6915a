// Compute entry point of the ray caster (raycast.glsl): one invocation per
// pixel in 8x8 tiles, writing the colour image directly.
layout(local_size_x = 8, local_size_y = 8) in;
layout(rgba32f, binding = 0) uniform writeonly image2D uImage;

void main() {
  const ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
  if (any(greaterThanEqual(pixel, ivec2(uViewport)))) return;
  imageStore(uImage, pixel, castRay(vec2(pixel) + 0.5));
}
