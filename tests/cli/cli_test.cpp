// The `volstream` binary as a user runs it: exit status, the one-line "error:"
// contract, --help on every subcommand, and JSON output.
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "test_dir.h"

namespace {

struct RunResult {
  int status = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};

RunResult run(const std::string& args, const volstream::testing::TestDir& dir) {
  const std::string errFile = dir.file("stderr.txt");
  const std::string cmd = std::string(VS_CLI_PATH) + " " + args + " 2>" + errFile;
  RunResult r;
  FILE* p = ::popen(cmd.c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf{};
  std::size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  auto errBytes = volstream::testing::readBytes(errFile);
  r.err.assign(reinterpret_cast<const char*>(errBytes.data()), errBytes.size());
  return r;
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
  for (const char* sub : {"import-info", "phantom"}) {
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
  ASSERT_EQ(run("phantom --kind shepp-logan --dims 33 30 17 --type u16 -q -o " + raw, dir).status, 0);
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
  EXPECT_EQ(ja["max"], 65535.0);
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
  EXPECT_GE(j["max"].get<double>(), 200.0);
}

}  // namespace
