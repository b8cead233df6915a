// Fragment entry point of the ray caster (raycast.glsl): one ray per fragment
// of a triangle covering the viewport.
layout(location = 0) out vec4 fragColor;

void main() {
  fragColor = castRay(gl_FragCoord.xy);
}
