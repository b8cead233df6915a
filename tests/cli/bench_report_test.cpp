// `volstream bench report` as a user runs it: the report's table, its plot and
// worst-view images, and the one-line error contract.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <png.h>

#include "cli_testing.h"
#include "test_dir.h"

namespace {

using volstream::testing::RunResult;
using volstream::testing::TestDir;

RunResult run(const std::string& args, const TestDir& dir) {
  return volstream::testing::runCommand(std::string(VS_CLI_PATH) + " " + args, dir);
}

struct ReportRow {
  std::string label;
  double ms = 0, psnr = 0, maxError = 0;
  double uploadedMiB = 0;
};

// The rows of report.md's tables: lines "| N | label | ms | ... |".
std::vector<ReportRow> readRows(const std::string& path) {
  std::ifstream in(path);
  std::vector<ReportRow> rows;
  for (std::string line; std::getline(in, line);) {
    if (line.size() < 3 || line[0] != '|' || !std::isdigit(static_cast<unsigned char>(line[2])))
      continue;
    std::vector<std::string> cells;
    std::stringstream s(line.substr(1));
    for (std::string cell; std::getline(s, cell, '|');) cells.push_back(cell);
    if (cells.size() < 8) continue;
    rows.push_back({cells[1].substr(1, cells[1].size() - 2), std::stod(cells[2]),
                    std::stod(cells[5]), std::stod(cells[7]), std::stod(cells[4])});
  }
  return rows;
}

struct PngSize {
  bool ok = false;
  unsigned width = 0, height = 0;
};

// Decodes the whole file (libpng's simplified API), not only its header.
PngSize decodePng(const std::string& path) {
  png_image image{};
  image.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&image, path.c_str())) return {};
  image.format = PNG_FORMAT_RGBA;
  std::vector<png_byte> pixels(PNG_IMAGE_SIZE(image));
  const bool ok = png_image_finish_read(&image, nullptr, pixels.data(), 0, nullptr) != 0;
  return {ok, image.width, image.height};
}

TEST(BenchReport, QuickReportHasARowPerSettingWithPlausibleErrorsAndAPlot) {
  TestDir dir;
  const std::string store = dir.file("phantom.vbs"), out = dir.file("report");
  ASSERT_EQ(run("build phantom:shepp-logan:48x48x48 -q --brick 16 -o " + store, dir).status, 0);
  const RunResult r = run("bench report " + store + " --quick --size 64 --views 2 -o " + out, dir);
  ASSERT_EQ(r.status, 0) << r.err;
  // One summary line on stdout naming the report.
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1) << r.out;
  EXPECT_NE(r.out.find("report.md"), std::string::npos) << r.out;

  const std::vector<ReportRow> rows = readRows(out + "/report.md");
  // The quick grid: full resolution, LOD 1, steps 1 and 2, pre-integration,
  // jitter, shading, error budget, adaptive sampling.
  ASSERT_EQ(rows.size(), 9u);
  const ReportRow* finest = nullptr;
  double bestPsnr = 0;
  for (const ReportRow& row : rows) {
    SCOPED_TRACE(row.label);
    // No row of the reference against itself.
    EXPECT_NE(row.label.rfind("reference", 0), 0u);
    EXPECT_NE(row.label.rfind("CPU", 0), 0u);
    // Finite (an identical image would be +inf) and in a plausible band.
    EXPECT_TRUE(std::isfinite(row.psnr));
    EXPECT_GT(row.psnr, 15.0);
    EXPECT_LT(row.psnr, 120.0);
    EXPECT_GT(row.ms, 0.0);
    EXPECT_GE(row.maxError, 0.0);
    EXPECT_LE(row.maxError, 255.0);
    if (row.label.rfind("full resolution", 0) == 0) finest = &row;
    if (row.label.find("shading") == std::string::npos) bestPsnr = std::max(bestPsnr, row.psnr);
  }
  // The first row has the finest step (0.5) at full resolution: no other
  // unshaded row is more than 1 dB closer to the reference.
  ASSERT_NE(finest, nullptr);
  EXPECT_GE(finest->psnr, bestPsnr - 1.0);
  for (const ReportRow& row : rows) {
    if (row.label.rfind("step ", 0) == 0) {
      EXPECT_LT(row.psnr, finest->psnr + 1e-9) << row.label;
    }
  }

  const PngSize plot = decodePng(out + "/phantom-plot.png");
  EXPECT_TRUE(plot.ok);
  EXPECT_EQ(plot.width, 800u);
  EXPECT_EQ(plot.height, 560u);
  // Each row's worst view: frame, reference and difference side by side.
  const PngSize worst = decodePng(out + "/phantom/worst-01.png");
  EXPECT_TRUE(worst.ok);
  EXPECT_EQ(worst.width, 3u * 64u + 8u);
  EXPECT_TRUE(std::filesystem::exists(out + "/phantom/worst-09.png"));
}

// --codecs rebuilds the store's level 0 (decoded through the store) with each
// codec: the lossless rebuilds render exactly what the store itself renders;
// vq's bricks decoded on the GPU render what they render decoded on the CPU,
// for fewer bytes uploaded.
TEST(BenchReport, CodecRowsRebuildLevelZeroAndLosslessOnesMatchTheStore) {
  TestDir dir;
  const std::string store = dir.file("c.vbs"), out = dir.file("report");
  ASSERT_EQ(run("build phantom:shepp-logan:32x32x32 -q --brick 16 -o " + store, dir).status, 0);
  const RunResult r = run(
      "bench report " + store + " --quick --codecs --size 32 --views 1 --reps 1 -o " + out, dir);
  ASSERT_EQ(r.status, 0) << r.err;
  const std::vector<ReportRow> rows = readRows(out + "/report.md");
  ASSERT_EQ(rows.size(), 9u + 8u);  // raw, zstd, wavelet x3, vq (GPU, CPU decoding), zfp
  const ReportRow& byDefault = rows[0];
  const ReportRow *vqGpu = nullptr, *vqCpu = nullptr;
  for (const ReportRow& row : rows) {
    if (row.label.rfind("codec vq", 0) != 0) continue;
    if (row.label.ends_with("decoded on the GPU")) vqGpu = &row;
    if (row.label.ends_with("decoded on the CPU")) vqCpu = &row;
  }
  ASSERT_TRUE(vqGpu && vqCpu);
  EXPECT_DOUBLE_EQ(vqGpu->psnr, vqCpu->psnr);
  EXPECT_DOUBLE_EQ(vqGpu->maxError, vqCpu->maxError);
  EXPECT_LT(vqGpu->uploadedMiB, vqCpu->uploadedMiB);
  int codecRows = 0;
  for (const ReportRow& row : rows) {
    if (row.label.rfind("codec ", 0) != 0) continue;
    ++codecRows;
    SCOPED_TRACE(row.label);
    if (row.label.rfind("codec raw", 0) == 0 || row.label.rfind("codec zstd", 0) == 0)
      EXPECT_DOUBLE_EQ(row.psnr, byDefault.psnr);
    else
      EXPECT_LE(row.psnr, byDefault.psnr + 1.0);  // lossy: not better than the original
  }
  EXPECT_EQ(codecRows, 8);
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(out + "/stores"),
                          std::filesystem::directory_iterator()),
            7);
}

TEST(BenchReport, BadStorePathIsAOneLineError) {
  TestDir dir;
  const RunResult r =
      run("bench report " + dir.file("missing.vbs") + " --quick -o " + dir.file("out"), dir);
  EXPECT_NE(r.status, 0);
  EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find("missing.vbs"), std::string::npos) << r.err;
  EXPECT_FALSE(std::filesystem::exists(dir.file("out") + "/report.md"));
}

TEST(BenchReport, HelpDescribesTheOptions) {
  TestDir dir;
  const RunResult r = run("bench report --help", dir);
  EXPECT_EQ(r.status, 0);
  for (const char* option : {"--views", "--size", "--quick", "--codecs", "--reps"})
    EXPECT_NE(r.out.find(option), std::string::npos) << option;
}

}  // namespace
