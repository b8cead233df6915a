// Shared pieces of the render tests: one GL context for the whole binary (debug
// output on, errors collected), and small phantom stores built per test.
#pragma once

#include <cmath>
#include <memory>
#include <string>

#include <gtest/gtest.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/reference_renderer.h>
#include <volstream/render/renderer.h>

#include "test_dir.h"

namespace volstream::render::testing {

// The most two renders of the same bricks differ where the bricks lie in other
// atlas slots (or atlases of other sizes): the texture unit's float filter
// weights round differently at other texel positions (measured up to 9.4e-5),
// an eighth of an 8-bit step.
inline constexpr double kSlotPlacementTolerance = 5e-4;

/// The process-wide debug GL context (created on first use; GL tests run on
/// whatever EGL gives, llvmpipe here). Every GL test ends with expectNoGlErrors().
inline GlContext& glContext() {
  static GlContext context(GlContextOptions{EglPlatform::kAuto, -1, true});
  return context;
}

/// Fails the test with the collected KHR_debug error messages, if any.
inline void expectNoGlErrors() {
  for (const auto& e : glContext().takeDebugErrors()) ADD_FAILURE() << e;
}

inline const codec::CodecRegistry& codecs() {
  static const codec::CodecRegistry registry = codec::CodecRegistry::withBuiltins();
  return registry;
}

/// Builds `spec` (e.g. "phantom:shepp-logan:48x48x48:u8") into dir/name.vbs.
inline std::shared_ptr<const brickstore::Store> buildPhantomStore(
    const volstream::testing::TestDir& dir, const std::string& name, const std::string& spec,
    std::uint32_t brickSize, std::uint32_t apron = 1, const std::string& codecId = "zstd") {
  auto parsed = brickstore::parsePhantomSpec(spec);
  auto source = brickstore::makePhantomSource(*parsed);
  brickstore::BuildOptions options;
  options.brickSize = brickSize;
  options.apron = apron;
  options.codec = codecId;
  options.threads = 2;
  const std::string path = dir.file(name + ".vbs");
  brickstore::buildStore(*source, path, options, codecs());
  return brickstore::Store::open(path);
}

/// A phantom store (built into its own directory) with the GPU renderer and
/// the CPU reference over it: the setup most render tests start from.
struct PhantomScene {
  PhantomScene(const std::string& spec, std::uint32_t brickSize)
      : store(buildPhantomStore(dir, "scene", spec, brickSize)),
        renderer(glContext(), store, codecs()),
        reference(*store, codecs()) {}
  volstream::testing::TestDir dir;
  std::shared_ptr<const brickstore::Store> store;
  Renderer renderer;
  const ReferenceRenderer reference;
};

/// Renders until every wanted brick is resident (a static view converges),
/// at most `maxFrames` frames.
inline Frame renderConverged(Renderer& r, const Camera& c, const TransferFunction& tf,
                             const RenderSettings& s, int maxFrames = 64) {
  Frame f = r.render(c, tf, s);
  for (int i = 1; i < maxFrames && f.stats.completeness < 1.0; ++i) f = r.render(c, tf, s);
  return f;
}

/// Whether any channel of any pixel is NaN or infinite.
inline bool anyNonFinite(const Image& image) {
  for (float v : image.rgba)
    if (!std::isfinite(v)) return true;
  return false;
}

}  // namespace volstream::render::testing
