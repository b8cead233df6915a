// Compiling and linking GLSL programs with errors that name the shader.
#pragma once

#include <GL/glcorearb.h>

#include <string>
#include <string_view>
#include <vector>

namespace volstream::render::detail {

struct ShaderSource {
  std::string name;  ///< e.g. "raycast.frag.glsl", used in error messages
  GLenum stage = 0;  ///< GL_VERTEX_SHADER, GL_FRAGMENT_SHADER, ...
  std::string text;
};

/// Compiles and links; returns the program. Throws Error(kShaderCompile) with the
/// shader's (or program's) name and the driver's info log.
GLuint buildProgram(const std::string& programName, const std::vector<ShaderSource>& sources);

/// An embedded shader by file name (VS_CHECKs that it exists: a build error).
std::string_view embeddedShader(std::string_view name);

}  // namespace volstream::render::detail
