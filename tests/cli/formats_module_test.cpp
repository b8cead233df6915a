// The formats module (brickstore/format_module.h): what only renders or serves
// a store links neither OpenImageIO nor OpenVDB and never loads them; the
// inputs and outputs that need them load the module; without it they fail
// with one line and everything else still works.
#include <algorithm>
#include <cstdint>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <png.h>

#include "cli_testing.h"
#include "test_dir.h"

namespace {

using volstream::testing::RunResult;
using volstream::testing::TestDir;

RunResult run(const std::string& args, const TestDir& dir, const std::string& env = "") {
  return volstream::testing::runCommand(env + " " + std::string(VS_CLI_PATH) + " " + args, dir);
}

bool mentionsHeavyLibraries(const std::string& text) {
  return text.find("libOpenImageIO") != std::string::npos ||
         text.find("libopenvdb") != std::string::npos;
}

// Every shared object the dynamic loader maps for `binary`, one per line.
std::string lddOf(const std::string& binary, const TestDir& dir) {
  const RunResult r = volstream::testing::runCommand("ldd " + binary, dir);
  EXPECT_EQ(r.status, 0) << r.err;
  return r.out;
}

// Gray 8-bit PNG slices through libpng's simplified API.
void writeGrayPng(const std::string& path, int w, int h, std::uint8_t base) {
  std::vector<std::uint8_t> pixels(std::size_t(w) * std::size_t(h));
  for (std::size_t i = 0; i < pixels.size(); ++i) pixels[i] = std::uint8_t(base + i % 7);
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  image.width = png_uint_32(w);
  image.height = png_uint_32(h);
  image.format = PNG_FORMAT_GRAY;
  ASSERT_NE(png_image_write_to_file(&image, path.c_str(), 0, pixels.data(), 0, nullptr), 0)
      << image.message;
}

TEST(FormatsModule, TheProgramAndTheRenderAndServerLibrariesLinkNeitherOpenImageIoNorOpenVdb) {
  TestDir dir;
  for (const char* binary : {VS_CLI_PATH, VS_RENDER_LIBRARY, VS_SERVER_LIBRARY}) {
    const std::string libs = lddOf(binary, dir);
    EXPECT_NE(libs.find("libvolstream_brickstore"), std::string::npos) << binary << "\n" << libs;
    EXPECT_FALSE(mentionsHeavyLibraries(libs)) << binary << "\n" << libs;
  }
  // The check can fail: the module itself links both.
  EXPECT_TRUE(mentionsHeavyLibraries(lddOf(VS_FORMATS_MODULE, dir)));
}

TEST(FormatsModule, RenderingToPngNeverLoadsItAndExrOutputDoes) {
  TestDir dir;
  const std::string store = dir.file("s.vbs");
  ASSERT_EQ(run("build phantom:shepp-logan:24x24x24 -q -o " + store, dir).status, 0);
  // LD_DEBUG=files: the loader names every object it maps, on stderr.
  const RunResult png =
      run("render " + store + " --size 16 16 -o " + dir.file("a.png"), dir, "LD_DEBUG=files");
  ASSERT_EQ(png.status, 0) << png.err.substr(png.err.size() > 2000 ? png.err.size() - 2000 : 0);
  EXPECT_NE(png.err.find("libEGL"), std::string::npos);  // the log is there
  EXPECT_EQ(png.err.find("libvolstream_formats"), std::string::npos);
  EXPECT_FALSE(mentionsHeavyLibraries(png.err));

  const RunResult exr =
      run("render " + store + " --size 16 16 -o " + dir.file("a.exr"), dir, "LD_DEBUG=files");
  ASSERT_EQ(exr.status, 0);
  EXPECT_NE(exr.err.find("libvolstream_formats"), std::string::npos);
  EXPECT_TRUE(mentionsHeavyLibraries(exr.err));
  const auto bytes = volstream::testing::readBytes(dir.file("a.exr"));
  ASSERT_GE(bytes.size(), 4u);
  EXPECT_EQ(std::uint8_t(bytes[0]), 0x76);  // the OpenEXR magic 76 2f 31 01
  EXPECT_EQ(std::uint8_t(bytes[1]), 0x2f);
}

TEST(FormatsModule, APngStackBuildsThroughTheModule) {
  TestDir dir;
  for (int z = 0; z < 5; ++z)
    writeGrayPng(dir.file("slice_00" + std::to_string(z) + ".png"), 20, 12, std::uint8_t(10 * z));
  const std::string store = dir.file("stack.vbs");
  const RunResult r = run("build " + dir.path().string() + " -q -o " + store, dir);
  ASSERT_EQ(r.status, 0) << r.err;
  const RunResult info = run("info " + store, dir);
  ASSERT_EQ(info.status, 0);
  EXPECT_NE(info.out.find("20x12x5"), std::string::npos) << info.out;
}

TEST(FormatsModule, WithoutTheModuleItsFormatsFailInOneLineAndTheRestWorks) {
  TestDir dir;
  const std::string missing = "VOLSTREAM_FORMATS_MODULE=" + dir.file("absent.so");
  for (int z = 0; z < 2; ++z)
    writeGrayPng(dir.file("slice_00" + std::to_string(z) + ".png"), 8, 8, 1);
  const auto expectOneLine = [](const RunResult& r, const std::string& fragment) {
    EXPECT_NE(r.status, 0);
    EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
    EXPECT_NE(r.err.find(fragment), std::string::npos) << r.err;
  };
  expectOneLine(run("build " + dir.path().string() + " -q -o " + dir.file("x.vbs"), dir, missing),
                "cannot load the formats module " + dir.file("absent.so"));

  const std::string store = dir.file("p.vbs");
  ASSERT_EQ(run("build phantom:cloud:20x20x20 -q -o " + store, dir, missing).status, 0);
  EXPECT_EQ(run("render " + store + " --size 8 8 -o " + dir.file("a.png"), dir, missing).status, 0);
  expectOneLine(run("render " + store + " --size 8 8 -o " + dir.file("a.exr"), dir, missing),
                "cannot load the formats module");
}

}  // namespace
