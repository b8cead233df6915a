// The headless EGL/GL 4.5 context and shader building.
#include <volstream/render/gl_context.h>

#include <gtest/gtest.h>

#include <volstream/render/errc.h>

#include "gl_program.h"
#include "render_testing.h"

namespace volstream::render {
namespace {

using testing::expectNoGlErrors;
using testing::glContext;

TEST(GlContext, CreatesADebugGl45CoreContext) {
  GlContext& ctx = glContext();
  EXPECT_FALSE(ctx.renderer().empty());
  EXPECT_TRUE(ctx.debugEnabled());
  GLint major = 0, minor = 0;
  glGetIntegerv(GL_MAJOR_VERSION, &major);
  glGetIntegerv(GL_MINOR_VERSION, &minor);
  EXPECT_GE(major * 10 + minor, 45);
  GLint flags = 0;
  glGetIntegerv(GL_CONTEXT_PROFILE_MASK, &flags);
  EXPECT_TRUE(flags & GL_CONTEXT_CORE_PROFILE_BIT);
  std::printf("  GL: %s | %s | EGL %s\n", ctx.renderer().c_str(), ctx.version().c_str(),
              ctx.platformDescription().c_str());
  expectNoGlErrors();
}

TEST(GlContext, DebugOutputCollectsErrors) {
  glContext();
  glBindTexture(GL_TEXTURE_3D, 0xDEADBEEF);  // not a texture name: GL_INVALID_OPERATION
  const auto errors = glContext().takeDebugErrors();
  EXPECT_FALSE(errors.empty());
  while (glGetError() != GL_NO_ERROR) {
  }
}

TEST(GlContext, PlatformNamesParse) {
  EXPECT_EQ(parseEglPlatform("surfaceless"), EglPlatform::kSurfaceless);
  EXPECT_EQ(parseEglPlatform("device"), EglPlatform::kDevice);
  EXPECT_EQ(parseEglPlatform("auto"), EglPlatform::kAuto);
  EXPECT_FALSE(parseEglPlatform("x11"));
}

TEST(GlProgram, CompileErrorsNameTheShaderAndCarryTheLog) {
  glContext();
  try {
    detail::buildProgram("broken", {{"broken.frag.glsl", GL_FRAGMENT_SHADER,
                                     "#version 450 core\nvoid main() { undefined_call(); }\n"}});
    ADD_FAILURE() << "compiled";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kShaderCompile);
    const std::string what = e.what();
    EXPECT_NE(what.find("broken.frag.glsl"), std::string::npos) << what;
    EXPECT_NE(what.find("undefined_call"), std::string::npos) << what;
  }
  glContext().takeDebugErrors();  // a failed compile may be reported there too
}

}  // namespace
}  // namespace volstream::render
