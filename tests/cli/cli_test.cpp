// The `volstream` binary as a user runs it: exit status, the one-line "error:"
// contract, --help on every subcommand, and JSON output.
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>

#include <fmt/format.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "cli_testing.h"
#include "test_dir.h"

extern "C" char** environ;

namespace {

using volstream::testing::RunResult;

RunResult run(const std::string& args, const volstream::testing::TestDir& dir) {
  return volstream::testing::runCommand(std::string(VS_CLI_PATH) + " " + args, dir);
}

// The error contract: non-zero exit, exactly one line on stderr, starting "error:".
void expectOneLineError(const RunResult& r, const std::string& fragment) {
  EXPECT_NE(r.status, 0);
  EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find(fragment), std::string::npos) << r.err;
}

TEST(Cli, PrintsVersionAndHelpForEverySubcommand) {
  volstream::testing::TestDir dir;
  RunResult v = run("--version", dir);
  EXPECT_EQ(v.status, 0);
  EXPECT_NE(v.out.find("volstream "), std::string::npos);
  for (const char* sub : {"import-info", "phantom", "build", "info", "verify", "extract"}) {
    RunResult h = run(std::string(sub) + " --help", dir);
    EXPECT_EQ(h.status, 0) << sub;
    EXPECT_NE(h.out.find("Usage:"), std::string::npos) << sub;
  }
}

TEST(Cli, UnknownInputFormatIsAOneLineError) {
  volstream::testing::TestDir dir;
  volstream::testing::writeBytes(dir.file("mystery.bin"), std::vector<std::byte>(10));
  expectOneLineError(run("import-info " + dir.file("mystery.bin"), dir), "cannot tell the format");
}

TEST(Cli, MissingFileIsAOneLineErrorNamingIt) {
  volstream::testing::TestDir dir;
  expectOneLineError(run("import-info " + dir.file("absent.nii") + " --quiet", dir), "absent.nii");
}

TEST(Cli, AbsurdPhantomDimensionsAreRejected) {
  volstream::testing::TestDir dir;
  expectOneLineError(run("import-info phantom:cloud:1000000000x4x4 --quiet", dir),
                     "exceed the limit");
}

TEST(Cli, BadOptionValueIsAOneLineError) {
  volstream::testing::TestDir dir;
  expectOneLineError(run("phantom --kind teapot --dims 4 4 4 -o " + dir.file("x.raw"), dir),
                     "--kind");
}

TEST(Cli, PhantomWrittenAsRawImportsWithTheSameStatistics) {
  volstream::testing::TestDir dir;
  const std::string raw = dir.file("sl.raw");
  ASSERT_EQ(run("phantom --kind shepp-logan --dims 33 30 17 --type u16 -q -o " + raw, dir).status,
            0);
  EXPECT_EQ(std::filesystem::file_size(raw), 33u * 30 * 17 * 2);
  RunResult a = run("import-info phantom:shepp-logan:33x30x17:u16 --json", dir);
  RunResult b = run("import-info " + raw + " --dims 33 30 17 --type u16 --json", dir);
  ASSERT_EQ(a.status, 0) << a.err;
  ASSERT_EQ(b.status, 0) << b.err;
  auto ja = nlohmann::json::parse(a.out), jb = nlohmann::json::parse(b.out);
  for (const char* key : {"dims", "type", "min", "max", "mean", "nan_count", "histogram"})
    EXPECT_EQ(ja[key], jb[key]) << key;
  EXPECT_EQ(ja["dims"], nlohmann::json({33, 30, 17}));
  EXPECT_EQ(ja["type"], "u16");
  EXPECT_EQ(ja["min"], 0.0);
  // At 33 voxels across no voxel lies wholly inside the thin skull (rho 1), so
  // the partial-volume maximum is below the top of the range.
  EXPECT_GT(ja["max"].get<double>(), 0.5 * 65535.0);
  EXPECT_LE(ja["max"].get<double>(), 65535.0);
  EXPECT_EQ(ja["spacing"], nlohmann::json({1.0, 1.0, 1.0}));
}

TEST(Cli, ImportInfoReadsTheRealMriWithTheHeaderDimensions) {
  volstream::testing::TestDir dir;
  const std::string mri = "/usr/share/mricron/templates/ch2better.nii.gz";
  ASSERT_TRUE(std::filesystem::exists(mri)) << "install mricron-data (scripts/setup)";
  RunResult r = run("import-info " + mri + " --json", dir);
  ASSERT_EQ(r.status, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["dims"], nlohmann::json({301, 370, 316}));
  EXPECT_EQ(j["type"], "u8");
  EXPECT_EQ(j["spacing"], nlohmann::json({0.5, 0.5, 0.5}));
  EXPECT_EQ(j["nan_count"], 0);
  // Measured independently (Python's gzip over the 352-byte-offset voxels):
  // min 0, max 130, mean 34.72327.
  EXPECT_EQ(j["min"], 0.0);
  EXPECT_EQ(j["max"], 130.0);
  EXPECT_NEAR(j["mean"].get<double>(), 34.72327, 1e-4);
}

// Starts `volstream ARGS...` in the background; returns its pid.
pid_t spawnCli(const std::vector<std::string>& args) {
  std::vector<std::string> argv{VS_CLI_PATH};
  argv.insert(argv.end(), args.begin(), args.end());
  std::vector<char*> cargv;
  for (auto& a : argv) cargv.push_back(a.data());
  cargv.push_back(nullptr);
  pid_t pid = -1;
  if (::posix_spawn(&pid, VS_CLI_PATH, nullptr, nullptr, cargv.data(), environ) != 0) return -1;
  return pid;
}

// Waits until a hidden temporary of the build appears in `dir` and has grown
// past `bytes`, i.e. the builder is writing bricks.
bool waitForTempFile(const std::filesystem::path& dir, std::uintmax_t bytes) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (std::chrono::steady_clock::now() < deadline) {
    for (const auto& e : std::filesystem::directory_iterator(dir)) {
      std::error_code ec;
      if (e.path().filename().string().find(".tmp-") != std::string::npos &&
          std::filesystem::file_size(e.path(), ec) > bytes)
        return true;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return false;
}

TEST(Cli, KilledBuildLeavesNoStore) {
  volstream::testing::TestDir dir;
  const std::string out = dir.file("big.vbs");
  pid_t pid = spawnCli({"build", "phantom:marschner-lobb:256x256x512:u16", "-o", out, "-q",
                        "--codec", "raw", "--background", "0"});
  ASSERT_GT(pid, 0);
  ASSERT_TRUE(waitForTempFile(dir.path(), 1 << 20)) << "the build never started writing";
  ::kill(pid, SIGKILL);
  int st = 0;
  ::waitpid(pid, &st, 0);
  ASSERT_TRUE(WIFSIGNALED(st));
  EXPECT_FALSE(std::filesystem::exists(out));
}

TEST(Cli, KilledRebuildLeavesTheExistingStoreUnchanged) {
  volstream::testing::TestDir dir;
  const std::string out = dir.file("store.vbs");
  ASSERT_EQ(run("build phantom:shepp-logan:40x40x40 -q --brick 8 -o " + out, dir).status, 0);
  const auto before = volstream::testing::readBytes(out);
  pid_t pid = spawnCli({"build", "phantom:marschner-lobb:256x256x512:u16", "-o", out, "-q",
                        "--codec", "raw", "--background", "0"});
  ASSERT_GT(pid, 0);
  ASSERT_TRUE(waitForTempFile(dir.path(), 1 << 20));
  ::kill(pid, SIGKILL);
  int st = 0;
  ::waitpid(pid, &st, 0);
  EXPECT_EQ(volstream::testing::readBytes(out), before);
  EXPECT_EQ(run("verify -q " + out, dir).status, 0);
}

TEST(Cli, BuildInfoVerifyExtractRoundTrip) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("sl.vbs"), raw = dir.file("sl.raw"), ex = dir.file("ex.raw");
  ASSERT_EQ(run("phantom --kind shepp-logan --dims 45 38 29 --type i16 -q -o " + raw, dir).status,
            0);
  RunResult b =
      run("build " + raw + " --dims 45 38 29 --type i16 --brick 16 --codec zstd --level 9 -q -o " +
              store,
          dir);
  ASSERT_EQ(b.status, 0) << b.err;
  EXPECT_NE(b.out.find("built " + store), std::string::npos) << b.out;
  RunResult info = run("info --json " + store, dir);
  ASSERT_EQ(info.status, 0) << info.err;
  auto j = nlohmann::json::parse(info.out);
  for (const char* key : {"dims", "type", "levels", "brick", "apron", "bricks_total",
                          "bricks_stored", "bricks_empty", "input_bytes", "stored_bytes", "ratio"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_EQ(j["dims"], nlohmann::json({45, 38, 29}));
  EXPECT_EQ(j["type"], "i16");
  EXPECT_EQ(j["brick"], 16);
  EXPECT_EQ(j["levels"][0]["max_error"], 0.0);
  EXPECT_GT(j["levels"][1]["max_error"].get<double>(), 0.0);
  EXPECT_EQ(j["metadata"]["codec_params"]["level"], "9");
  EXPECT_EQ(run("verify -q " + store, dir).status, 0);
  ASSERT_EQ(run("extract " + store + " --level 0 -o " + ex, dir).status, 0);
  EXPECT_EQ(volstream::testing::readBytes(ex), volstream::testing::readBytes(raw));
  // A sub-box of level 0 equals the same box cut from the input.
  ASSERT_EQ(run("extract " + store + " --level 0 --box 3 4 5 20 30 9 -o " + ex, dir).status, 0);
  const auto whole = volstream::testing::readBytes(raw);
  const auto part = volstream::testing::readBytes(ex);
  ASSERT_EQ(part.size(), 17u * 26 * 4 * 2);
  std::size_t n = 0;
  for (int z = 5; z < 9; ++z)
    for (int y = 4; y < 30; ++y)
      for (int x = 3; x < 20; ++x, n += 2)
        ASSERT_EQ(std::memcmp(&part[n], &whole[((z * 38 + y) * 45 + x) * 2], 2), 0);
}

// Format version 3 (the default, as 2) lists only bricks that are not implicitly
// empty; --format-version 1 writes the dense index, and both read the same.
TEST(Cli, FormatVersion1WritesTheDenseIndexAndBothVersionsReadTheSameVoxels) {
  volstream::testing::TestDir dir;
  const std::string spec = "phantom:cloud:48x40x36:u8";
  const std::string v1 = dir.file("v1.vbs"), v2 = dir.file("v2.vbs");
  ASSERT_EQ(run("build " + spec + " --brick 8 -q -o " + v2, dir).status, 0);
  ASSERT_EQ(run("build " + spec + " --brick 8 --format-version 1 -q -o " + v1, dir).status, 0);
  const auto j1 = nlohmann::json::parse(run("info --json " + v1, dir).out);
  const auto j2 = nlohmann::json::parse(run("info --json " + v2, dir).out);
  EXPECT_EQ(j1["version"], 1);
  EXPECT_EQ(j2["version"], 3);
  const std::uint64_t total = j2["bricks_total"], stored = j2["bricks_stored"];
  ASSERT_LT(stored, total) << "the test volume must have empty bricks";
  EXPECT_EQ(j1["index_bytes"].get<std::uint64_t>(), 48 * total);
  EXPECT_GE(j2["index_entries"].get<std::uint64_t>(), stored);
  EXPECT_EQ(j2["index_bytes"].get<std::uint64_t>(),
            8 * ((total + 63) / 64) + 48 * j2["index_entries"].get<std::uint64_t>());
  EXPECT_EQ(j1["index_entries"], j2["index_entries"]);
  EXPECT_LT(j2["stored_bytes"].get<std::uint64_t>(), j1["stored_bytes"].get<std::uint64_t>());
  const std::string e1 = dir.file("e1.raw"), e2 = dir.file("e2.raw");
  ASSERT_EQ(run("extract " + v1 + " --level 1 -o " + e1, dir).status, 0);
  ASSERT_EQ(run("extract " + v2 + " --level 1 -o " + e2, dir).status, 0);
  EXPECT_EQ(volstream::testing::readBytes(e1), volstream::testing::readBytes(e2));
  RunResult bad = run("build " + spec + " --format-version 4 -q -o " + dir.file("v4.vbs"), dir);
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.err.find("--format-version"), std::string::npos) << bad.err;
}

// --apron-coding: wavelet codes the interior by default and info says so; a
// version-2 store cannot say it, so the combination is refused in one line;
// stored and rebuilt aprons of a lossless codec read the same voxels.
TEST(Cli, ApronCodingDefaultsByCodecAndBothCodingsReadTheSameVoxels) {
  volstream::testing::TestDir dir;
  const std::string spec = "phantom:shepp-logan:40x36x30:u16";
  const std::string w = dir.file("w.vbs"), s = dir.file("s.vbs"), r = dir.file("r.vbs");
  ASSERT_EQ(run("build " + spec + " --brick 8 --codec wavelet --psnr 45 -q -o " + w, dir).status,
            0);
  EXPECT_EQ(nlohmann::json::parse(run("info --json " + w, dir).out)["apron_coding"], "rebuilt");
  EXPECT_NE(run("info " + w, dir).out.find("the apron is rebuilt from the neighbours"),
            std::string::npos);
  ASSERT_EQ(run("build " + spec + " --brick 8 -q -o " + s, dir).status, 0);
  EXPECT_EQ(nlohmann::json::parse(run("info --json " + s, dir).out)["apron_coding"], "stored");
  ASSERT_EQ(run("build " + spec + " --brick 8 --apron-coding rebuilt -q -o " + r, dir).status, 0);
  const auto js = nlohmann::json::parse(run("info --json " + s, dir).out);
  const auto jr = nlohmann::json::parse(run("info --json " + r, dir).out);
  EXPECT_EQ(jr["apron_coding"], "rebuilt");
  EXPECT_LT(jr["payload_bytes"].get<std::uint64_t>(), js["payload_bytes"].get<std::uint64_t>());
  EXPECT_EQ(run("verify " + r, dir).status, 0);
  const std::string es = dir.file("es.raw"), er = dir.file("er.raw");
  ASSERT_EQ(run("extract " + s + " --level 1 -o " + es, dir).status, 0);
  ASSERT_EQ(run("extract " + r + " --level 1 -o " + er, dir).status, 0);
  EXPECT_EQ(volstream::testing::readBytes(es), volstream::testing::readBytes(er));
  RunResult bad =
      run("build " + spec + " --brick 8 --apron-coding rebuilt --format-version 2 -q -o " +
              dir.file("bad.vbs"),
          dir);
  EXPECT_NE(bad.status, 0);
  EXPECT_NE(bad.err.find("cannot rebuild aprons"), std::string::npos) << bad.err;
  EXPECT_FALSE(std::filesystem::exists(dir.file("bad.vbs")));
}

// --psnr is the volume's: build prints what level 0 got, info shows each
// level's PSNR, and the level-0 figure lies in [P, P + 0.5].
TEST(Cli, BuildPsnrIsTheVolumesAndInfoReportsItPerLevel) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("w.vbs");
  RunResult b = run(
      "build phantom:shepp-logan:64x64x64:u16 -q --brick 16 --codec wavelet --psnr 42 -o " + store,
      dir);
  ASSERT_EQ(b.status, 0) << b.err;
  const std::size_t at = b.out.find("level 0: PSNR ");
  ASSERT_NE(at, std::string::npos) << b.out;
  const double printed = std::stod(b.out.substr(at + 14));
  RunResult info = run("info --json " + store, dir);
  ASSERT_EQ(info.status, 0) << info.err;
  const auto j = nlohmann::json::parse(info.out);
  const double psnr0 = j["levels"][0]["psnr_db"].get<double>();
  EXPECT_GE(psnr0, 42.0);
  EXPECT_LE(psnr0, 42.5);
  EXPECT_NEAR(printed, psnr0, 0.006);
  // Coarser levels are further from level 0 (their error includes the filter's).
  EXPECT_LT(j["levels"][1]["psnr_db"].get<double>(), psnr0);
  RunResult text = run("info " + store, dir);
  EXPECT_NE(text.out.find("PSNR dB"), std::string::npos) << text.out;
}

// Builds `mri` with the default wavelet codec at each (P, bound) and expects
// level 0 to take at most `bound` bits per voxel with its whole-volume PSNR
// in [P, P + 0.5], as `info --json` reports them.
void expectWaveletRate(const std::string& mri,
                       std::initializer_list<std::pair<double, double>> targets) {
  volstream::testing::TestDir dir;
  ASSERT_TRUE(std::filesystem::exists(mri)) << "install mricron-data (scripts/setup)";
  for (const auto& [psnr, bpv] : targets) {
    const std::string store = dir.file(fmt::format("w{}.vbs", psnr));
    RunResult b =
        run(fmt::format("build {} -q --codec wavelet --psnr {} -o {}", mri, psnr, store), dir);
    ASSERT_EQ(b.status, 0) << b.err;
    const auto j = nlohmann::json::parse(run("info --json " + store, dir).out);
    const auto& d = j["dims"];
    const double voxels = d[0].get<double>() * d[1].get<double>() * d[2].get<double>();
    const double l0 = j["levels"][0]["stored_bytes"].get<double>() * 8 / voxels;
    const double got = j["levels"][0]["psnr_db"].get<double>();
    EXPECT_LE(l0, bpv) << psnr << " dB";
    EXPECT_GE(got, psnr);
    EXPECT_LE(got, psnr + 0.5);
    std::printf("[rate] %s wavelet --psnr %.0f: level 0 %.3f bpv at %.2f dB\n", mri.c_str(), psnr,
                l0, got);
  }
}

// Issue 11's rate targets on the real MRI, as a user builds it: the default
// wavelet store of ch2better (bricks 32 + apron 2, aprons rebuilt) at 50 and
// 40 dB takes at most 0.97 and 0.37 level-0 bits per voxel (1.5x and 2x
// fewer than bricked ZFP's 1.458 and 0.748). Measured 0.925 and 0.351 (0.800
// and 0.299 with entropy=octree, which decodes at a third of the speed).
TEST(Cli, WaveletMeetsTheRateTargetsOnCh2better) {
  expectWaveletRate("/usr/share/mricron/templates/ch2better.nii.gz", {{50.0, 0.97}, {40.0, 0.37}});
}

// The same ratios to bricked ZFP on the float MRI: inia19's ZFP takes 0.603
// bpv at 50 dB and 0.175 at 40 dB (codec_rd, README "Codecs"), so the default
// wavelet store must take at most 0.603 / 1.5 and 0.175 / 2. Measured 0.248
// and 0.031.
TEST(Cli, WaveletKeepsTheRateRatiosOnInia19) {
  expectWaveletRate("/usr/share/mricron/templates/inia19-t1-brain.nii.gz",
                    {{50.0, 0.603 / 1.5}, {40.0, 0.175 / 2}});
}

// --adaptive on|off and --adaptive-tolerance reach the renderer: a loose
// tolerance strides some sub-blocks (the stats JSON counts them), off strides
// none, and a bad value is one error line naming the option.
TEST(Cli, RenderAdaptiveSamplingFlags) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("a.vbs"), stats = dir.file("s.json");
  ASSERT_EQ(run("build phantom:shepp-logan:32x32x32 -q --brick 16 -o " + store, dir).status, 0);
  auto strided = [&](const std::string& flags) {
    RunResult r = run("render " + store + " --size 24 24 --lod-tolerance 0 " + flags + " --stats " +
                          stats + " -o " + dir.file("a.png"),
                      dir);
    EXPECT_EQ(r.status, 0) << r.err;
    std::ifstream in(stats);
    const auto j = nlohmann::json::parse(in);
    const auto& byStride = j.back()["sub_blocks_by_stride"];
    return byStride[1].get<int>() + byStride[2].get<int>() + byStride[3].get<int>();
  };
  EXPECT_GT(strided("--adaptive on --adaptive-tolerance 1"), 0);
  EXPECT_EQ(strided("--adaptive on --adaptive-tolerance 0"), 0);
  EXPECT_EQ(strided("--adaptive off --adaptive-tolerance 1"), 0);
  RunResult help = run("render --help", dir);
  EXPECT_NE(help.out.find("--adaptive-tolerance"), std::string::npos);
  expectOneLineError(run("render " + store + " --adaptive maybe -o " + dir.file("b.png"), dir),
                     "--adaptive");
  expectOneLineError(
      run("render " + store + " --adaptive on --adaptive-tolerance -1 -o " + dir.file("b.png"),
          dir),
      "--adaptive-tolerance");
}

// --stats writes each frame's stage times (issue 10): select, page, classify,
// cast and read-back, each >= 0 and together within the frame's ms; the
// first frame pages every brick in, the second pages none.
TEST(Cli, RenderStatsJsonHasTheFrameStages) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("st.vbs"), stats = dir.file("st.json");
  ASSERT_EQ(run("build phantom:shepp-logan:32x32x32 -q --brick 16 -o " + store, dir).status, 0);
  RunResult r = run("render " + store + " --size 24 24 --lod-tolerance 0 --orbit 2 --stats " +
                        stats + " -o " + dir.file("orbit"),
                    dir);
  ASSERT_EQ(r.status, 0) << r.err;
  std::ifstream in(stats);
  const auto j = nlohmann::json::parse(in);
  ASSERT_EQ(j.size(), 2u);
  for (const auto& frame : j) {
    const auto& stages = frame["stages_ms"];
    double sum = 0;
    for (const char* stage : {"select", "page", "classify", "cast", "read_back"}) {
      ASSERT_TRUE(stages.contains(stage)) << stage << " in " << frame.dump();
      EXPECT_GE(stages[stage].get<double>(), 0.0) << stage;
      sum += stages[stage].get<double>();
    }
    EXPECT_EQ(stages.size(), 5u) << stages.dump();
    EXPECT_LE(sum, frame["ms"].get<double>() * (1 + 1e-9)) << frame.dump();
  }
  EXPECT_GT(j[0]["uploads"].get<int>(), 0);
  EXPECT_EQ(j[1]["uploads"].get<int>(), 0);
}

// --reference-out writes the CPU reference of the view beside the GPU image
// (same size, PNG) and implies --reference (the PSNR line).
TEST(Cli, RenderWritesTheCpuReferenceImageWhenAsked) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("r.vbs"), ref = dir.file("ref.png");
  ASSERT_EQ(run("build phantom:shepp-logan:32x32x32 -q --brick 16 -o " + store, dir).status, 0);
  RunResult r =
      run("render " + store + " --size 40 24 --reference-out " + ref + " -o " + dir.file("gpu.png"),
          dir);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_NE(r.out.find("vs reference: PSNR"), std::string::npos) << r.out;
  const auto png = volstream::testing::readBytes(ref);
  ASSERT_GE(png.size(), 24u);
  auto be32 = [&](std::size_t at) {
    return (std::uint32_t(std::uint8_t(png[at])) << 24) |
           (std::uint32_t(std::uint8_t(png[at + 1])) << 16) |
           (std::uint32_t(std::uint8_t(png[at + 2])) << 8) |
           std::uint32_t(std::uint8_t(png[at + 3]));
  };
  EXPECT_EQ(std::memcmp(png.data() + 1, "PNG", 3), 0);
  EXPECT_EQ(be32(16), 40u);  // IHDR width, height
  EXPECT_EQ(be32(20), 24u);
}

TEST(Cli, StoreCommandErrorsAreOneLine) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("s.vbs");
  ASSERT_EQ(run("build phantom:cloud:32x32x32 -q --brick 8 -o " + store, dir).status, 0);
  expectOneLineError(run("extract " + store + " --level 9 -o " + dir.file("x.raw"), dir),
                     "--level 9 does not exist");
  expectOneLineError(
      run("extract " + store + " --level 0 --box 0 0 0 64 8 8 -o " + dir.file("x.raw"), dir),
      "outside level 0");
  expectOneLineError(
      run("build phantom:cloud:32x32x32 -q --codec zstd --level 40 -o " + store, dir), "level");
  expectOneLineError(run("build phantom:cloud:32x32x32 -q --codec zstd --psnr 40 -o " + store, dir),
                     "unknown parameter 'psnr'");
  expectOneLineError(run("info " + dir.file("absent.vbs"), dir), "absent.vbs: cannot open");
  auto bytes = volstream::testing::readBytes(store);
  bytes[bytes.size() / 2] ^= std::byte{0xFF};
  volstream::testing::writeBytes(dir.file("bad.vbs"), bytes);
  RunResult v = run("verify -q " + dir.file("bad.vbs"), dir);
  EXPECT_NE(v.status, 0);
  EXPECT_EQ(v.err.rfind("error: ", 0), 0u) << v.err;
}

}  // namespace

namespace {

// Option defaults come from a TOML file (--config or $VOLSTREAM_CONFIG); the
// command line wins; an unknown key is a one-line error naming it.
TEST(Cli, ConfigFileSetsDefaultsAndTheCommandLineWins) {
  volstream::testing::TestDir dir;
  const std::string store = dir.file("c.vbs");
  ASSERT_EQ(run("build phantom:cloud:48x48x48:u8 -q -o " + store, dir).status, 0);
  // The shipped file holds the built-in defaults and parses.
  RunResult shipped =
      run(std::string("--config ") + VS_SOURCE_DIR + "/config/volstream.toml render " + store +
              " --size 16 16 -o " + dir.file("a.png"),
          dir);
  ASSERT_EQ(shipped.status, 0) << shipped.err;
  const std::string cfg = dir.file("small.toml");
  {
    std::FILE* f = std::fopen(cfg.c_str(), "w");
    std::fputs("[render]\ngpu-budget = 1\n", f);
    std::fclose(f);
  }
  auto slots = [](const std::string& out) {
    const auto at = out.find("GPU cache ");
    return at == std::string::npos ? -1 : std::stoi(out.substr(at + 10));
  };
  RunResult small =
      run("--config " + cfg + " render " + store + " --size 16 16 -o " + dir.file("b.png"), dir);
  ASSERT_EQ(small.status, 0) << small.err;
  RunResult wins = run("--config " + cfg + " render " + store + " --gpu-budget 4 --size 16 16 -o " +
                           dir.file("c.png"),
                       dir);
  ASSERT_EQ(wins.status, 0) << wins.err;
  EXPECT_LT(slots(small.out), slots(wins.out));
  EXPECT_LT(slots(wins.out), slots(shipped.out));
  ::setenv("VOLSTREAM_CONFIG", cfg.c_str(), 1);
  RunResult env = run("render " + store + " --size 16 16 -o " + dir.file("d.png"), dir);
  ::unsetenv("VOLSTREAM_CONFIG");
  EXPECT_EQ(slots(env.out), slots(small.out)) << env.err;
  RunResult none = run("render " + store + " --size 16 16 -o " + dir.file("d.png"), dir);
  EXPECT_EQ(slots(none.out), slots(shipped.out));
  {
    std::FILE* f = std::fopen(cfg.c_str(), "w");
    std::fputs("[render]\ngpu-budgt = 1\n", f);
    std::fclose(f);
  }
  expectOneLineError(run("--config " + cfg + " render " + store + " -o " + dir.file("e.png"), dir),
                     "gpu-budgt");
  expectOneLineError(run("--config " + dir.file("absent.toml") + " info " + store, dir),
                     "absent.toml");
}

}  // namespace
