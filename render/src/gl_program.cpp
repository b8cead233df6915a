#include "gl_program.h"

#include <fmt/format.h>

#include <volstream/codec/check.h>
#include <volstream/render/errc.h>

#include "embedded_files.h"

namespace volstream::render::detail {

GLuint buildProgram(const std::string& programName, const std::vector<ShaderSource>& sources) {
  const GLuint program = glCreateProgram();
  std::vector<GLuint> shaders;
  auto cleanup = [&] {
    for (GLuint s : shaders) glDeleteShader(s);
  };
  for (const ShaderSource& src : sources) {
    const GLuint shader = glCreateShader(src.stage);
    shaders.push_back(shader);
    const GLchar* text = src.text.data();
    const GLint length = GLint(src.text.size());
    glShaderSource(shader, 1, &text, &length);
    glCompileShader(shader);
    GLint ok = GL_FALSE;
    glGetShaderiv(shader, GL_COMPILE_STATUS, &ok);
    if (!ok) {
      GLint logLength = 0;
      glGetShaderiv(shader, GL_INFO_LOG_LENGTH, &logLength);
      std::string log(std::size_t(std::max(logLength, 1)), '\0');
      glGetShaderInfoLog(shader, GLsizei(log.size()), nullptr, log.data());
      cleanup();
      glDeleteProgram(program);
      while (!log.empty() && (log.back() == '\0' || log.back() == '\n')) log.pop_back();
      throw Error(Errc::kShaderCompile, fmt::format("{}: compile failed: {}", src.name, log));
    }
    glAttachShader(program, shader);
  }
  glLinkProgram(program);
  cleanup();
  GLint ok = GL_FALSE;
  glGetProgramiv(program, GL_LINK_STATUS, &ok);
  if (!ok) {
    GLint logLength = 0;
    glGetProgramiv(program, GL_INFO_LOG_LENGTH, &logLength);
    std::string log(std::size_t(std::max(logLength, 1)), '\0');
    glGetProgramInfoLog(program, GLsizei(log.size()), nullptr, log.data());
    glDeleteProgram(program);
    while (!log.empty() && (log.back() == '\0' || log.back() == '\n')) log.pop_back();
    throw Error(Errc::kShaderCompile, fmt::format("program {}: link failed: {}", programName, log));
  }
  return program;
}

std::string_view embeddedShader(std::string_view name) {
  for (const auto& f : embedded::shaders())
    if (f.name == name) return f.text;
  VS_CHECK(!"shader not embedded");
  return {};
}

}  // namespace volstream::render::detail
