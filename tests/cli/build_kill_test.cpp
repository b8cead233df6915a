// SIGKILL `volstream build` at random points (issue 12, item 5): whatever the
// moment — before the temporary exists, while bricks are written, while the
// sections and footer are, around the rename — the output name holds either
// the previous good store, byte for byte, or the complete new one, never a
// partial file; and a rebuild afterwards succeeds.
#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "cli_testing.h"

extern char** environ;

namespace {

using Clock = std::chrono::steady_clock;
using volstream::testing::readBytes;
using volstream::testing::TestDir;

// `volstream build SPEC -o OUT` with its output discarded; returns its pid.
pid_t spawnBuild(const std::string& spec, const std::string& out) {
  std::vector<std::string> argv{VS_CLI_PATH, "build", spec,      "-o",   out,         "-q",
                                "--brick",   "8",     "--codec", "zstd", "--threads", "1"};
  std::vector<char*> cargv;
  for (auto& a : argv) cargv.push_back(a.data());
  cargv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&actions, 2, "/dev/null", O_WRONLY, 0);
  pid_t pid = -1;
  const int rc = ::posix_spawn(&pid, VS_CLI_PATH, &actions, nullptr, cargv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  return rc == 0 ? pid : -1;
}

// Waits for `pid` (at most 60 s, then kills it); its wait status.
int reap(pid_t pid) {
  const auto deadline = Clock::now() + std::chrono::seconds(60);
  int st = 0;
  while (::waitpid(pid, &st, WNOHANG) == 0) {
    if (Clock::now() > deadline) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &st, 0);
      ADD_FAILURE() << "volstream build did not finish within 60 s";
      return st;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  return st;
}

TEST(BuildKill, RandomSigkillsNeverLeaveAPartialStoreAndARebuildSucceeds) {
  TestDir dir;
  const std::string oldSpec = "phantom:shepp-logan:40x40x40:u8";
  const std::string newSpec = "phantom:marschner-lobb:64x64x48:u16";
  // The two stores a trial may leave (builds are deterministic): the old one,
  // and the new one, timed to spread the kills over the whole build.
  const std::string oldRef = dir.file("old-ref.vbs"), newRef = dir.file("new-ref.vbs");
  ASSERT_EQ(reap(spawnBuild(oldSpec, oldRef)), 0);
  const auto start = Clock::now();
  ASSERT_EQ(reap(spawnBuild(newSpec, newRef)), 0);
  const auto buildTime =
      std::chrono::duration_cast<std::chrono::microseconds>(Clock::now() - start);
  const auto oldBytes = readBytes(oldRef), newBytes = readBytes(newRef);
  ASSERT_NE(oldBytes, newBytes);

  const std::filesystem::path work = dir.path() / "work";
  std::filesystem::create_directory(work);
  const std::string out = (work / "store.vbs").string();
  const unsigned seed = std::random_device{}();
  std::mt19937 rng(seed);
  // Up to 110% of a whole build: some kills land after the rename.
  std::uniform_int_distribution<std::int64_t> delayUs(0, buildTime.count() * 11 / 10);
  int killed = 0, keptOld = 0, gotNew = 0, absent = 0;
  for (int trial = 0; trial < 10; ++trial) {
    SCOPED_TRACE("trial " + std::to_string(trial) + ", seed " + std::to_string(seed) +
                 ", build time " + std::to_string(buildTime.count()) + " us");
    const bool hadStore = trial % 3 != 2;  // every third trial builds where no store is
    std::filesystem::remove(out);
    if (hadStore) std::filesystem::copy_file(oldRef, out);
    const pid_t pid = spawnBuild(newSpec, out);
    ASSERT_GT(pid, 0);
    std::this_thread::sleep_for(std::chrono::microseconds(delayUs(rng)));
    ::kill(pid, SIGKILL);
    const int st = reap(pid);
    if (WIFSIGNALED(st)) ++killed;
    if (!std::filesystem::exists(out)) {
      EXPECT_FALSE(hadStore) << "the previous store vanished";
      ++absent;
      continue;
    }
    const auto bytes = readBytes(out);
    if (bytes == newBytes) {
      ++gotNew;
    } else {
      EXPECT_TRUE(hadStore && bytes == oldBytes)
          << "a partial or foreign file of " << bytes.size() << " bytes under the output name";
      ++keptOld;
    }
  }
  std::printf(
      "  10 kills (seed %u, build %.0f ms): %d killed mid-build, old kept %d, new %d, "
      "none %d\n",
      seed, double(buildTime.count()) / 1000, killed, keptOld, gotNew, absent);
  // The rebuild after all that succeeds, despite any temporaries left behind.
  ASSERT_EQ(reap(spawnBuild(newSpec, out)), 0);
  EXPECT_EQ(readBytes(out), newBytes);
  TestDir scratch;
  EXPECT_EQ(volstream::testing::runCommand(std::string(VS_CLI_PATH) + " verify -q " + out, scratch)
                .status,
            0);
}

}  // namespace
