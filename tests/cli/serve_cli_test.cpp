// `volstream serve` and `volstream-client` as a user runs them: the URL on the
// first stdout line, an orbit and a benchmark over a real socket, the one-line
// error contract, and exit 0 on SIGTERM.
#include <signal.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "child_process.h"
#include "cli_testing.h"
#include "test_dir.h"

namespace {

using namespace std::chrono_literals;
using volstream::testing::TestDir;

using Output = volstream::testing::RunResult;
using volstream::testing::ChildProcess;
using volstream::testing::runCommand;

// `volstream serve ARGS...`.
struct ServeProcess : ChildProcess {
  explicit ServeProcess(const std::vector<std::string>& args)
      : ChildProcess(withProgram(VS_CLI_PATH, "serve", args)) {}
  static std::vector<std::string> withProgram(std::string program, std::string command,
                                              const std::vector<std::string>& args) {
    std::vector<std::string> argv{std::move(program), std::move(command)};
    argv.insert(argv.end(), args.begin(), args.end());
    return argv;
  }
};

std::string buildStore(const TestDir& dir) {
  const std::string store = dir.file("phantom.vbs");
  const Output b = runCommand(
      std::string(VS_CLI_PATH) + " build phantom:shepp-logan:48x48x48:u8 --brick 16 -o " + store,
      dir);
  EXPECT_EQ(b.status, 0) << b.err;
  return store;
}

TEST(ServeCli, PrintsTheUrlFirstStreamsToTheClientAndExitsZeroOnSigterm) {
  TestDir dir;
  const std::string store = buildStore(dir);
  ServeProcess serve({store, "--port", "0"});
  const std::string url = serve.readLine();
  ASSERT_EQ(url.rfind("http://127.0.0.1:", 0), 0u) << url;

  const std::string client = VS_CLIENT_PATH;
  const Output list = runCommand(client + " " + url, dir);
  EXPECT_EQ(list.status, 0) << list.err;
  EXPECT_NE(list.out.find("phantom"), std::string::npos) << list.out;

  const std::string out = dir.file("orbit");
  const Output orbit = runCommand(client + " " + url + " --orbit 3 --size 64 64 --out " + out, dir);
  ASSERT_EQ(orbit.status, 0) << orbit.err;
  for (int i = 0; i < 3; ++i) {
    const auto frame = std::filesystem::path(out) / ("frame_000" + std::to_string(i) + ".png");
    EXPECT_TRUE(std::filesystem::exists(frame)) << frame;
    if (std::filesystem::exists(frame)) {
      EXPECT_GT(std::filesystem::file_size(frame), 100u);
    }
  }
  EXPECT_TRUE(std::filesystem::exists(std::filesystem::path(out) / "frames.json"));

  const Output bench = runCommand(
      client + " " + url + " --bench --json --seconds 2 --still-views 3 --size 64 64", dir);
  ASSERT_EQ(bench.status, 0) << bench.err;
  const auto j = nlohmann::json::parse(bench.out);
  for (const char* key : {"frames", "first_frame_ms_p50", "first_frame_ms_p99", "converged_ms_p50",
                          "fps", "bytes_per_frame"})
    EXPECT_TRUE(j.contains(key)) << key;
  EXPECT_GT(j["frames"].get<double>(), 0);
  EXPECT_GT(j["fps"].get<double>(), 0);

  const Output unknown = runCommand(client + " " + url + " --dataset nothing-here", dir);
  EXPECT_NE(unknown.status, 0);
  EXPECT_EQ(unknown.err.rfind("error: ", 0), 0u) << unknown.err;
  EXPECT_NE(unknown.err.find("unknown_dataset"), std::string::npos) << unknown.err;

  EXPECT_EQ(serve.stop(SIGTERM), 0);
}

// The port of "http://127.0.0.1:PORT/...".
std::string portOf(const std::string& url) {
  const auto colon = url.rfind(':');
  return url.substr(colon + 1, url.find('/', colon) - colon - 1);
}

TEST(ServeCli, TheClientReconnectsToARestartedServerAndFinishesItsOrbit) {
  TestDir dir;
  const std::string store = buildStore(dir);
  auto serve = std::make_unique<ServeProcess>(std::vector<std::string>{store, "--port", "0"});
  const std::string url = serve->readLine();
  ASSERT_EQ(url.rfind("http://127.0.0.1:", 0), 0u) << url;
  const std::string port = portOf(url);

  constexpr int kViews = 10;
  ChildProcess client({VS_CLIENT_PATH, url, "--orbit", std::to_string(kViews), "--size", "48", "48",
                       "--reconnect", "60", "--timeout", "60"});
  // Two views done, then the server dies without a word (SIGKILL) mid-orbit.
  for (int i = 0; i < 2; ++i) {
    const std::string line = client.readLine();
    ASSERT_EQ(line.rfind("view ", 0), 0u) << line;
  }
  EXPECT_EQ(serve->stop(SIGKILL), -1);
  // A while down (the client retries into a refused port), then back on the same port.
  std::this_thread::sleep_for(700ms);
  serve = std::make_unique<ServeProcess>(std::vector<std::string>{store, "--port", port});
  ASSERT_EQ(serve->readLine(), url);

  std::vector<std::string> lines;
  for (std::string line; !(line = client.readLine()).empty();) lines.push_back(line);
  ASSERT_EQ(client.wait(60s), 0);
  ASSERT_FALSE(lines.empty());
  EXPECT_EQ(std::count_if(lines.begin(), lines.end(),
                          [](const std::string& l) { return l.rfind("view ", 0) == 0; }),
            kViews - 2);
  EXPECT_NE(lines.back().find("1 reconnection(s)"), std::string::npos) << lines.back();
  EXPECT_EQ(serve->stop(SIGTERM), 0);
}

TEST(ServeCli, PublicAddressWithoutTokenIsAOneLineError) {
  TestDir dir;
  const std::string store = buildStore(dir);
  const Output r =
      runCommand(std::string(VS_CLI_PATH) + " serve " + store + " --bind 0.0.0.0 --port 0", dir);
  EXPECT_NE(r.status, 0);
  EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find("token"), std::string::npos) << r.err;
}

TEST(ServeCli, AMissingStoreIsAOneLineError) {
  TestDir dir;
  const Output r =
      runCommand(std::string(VS_CLI_PATH) + " serve " + dir.file("absent.vbs") + " --port 0", dir);
  EXPECT_NE(r.status, 0);
  EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  EXPECT_NE(r.err.find("absent.vbs"), std::string::npos) << r.err;
}

TEST(ServeCli, HelpListsTheContractOptions) {
  TestDir dir;
  const Output serve = runCommand(std::string(VS_CLI_PATH) + " serve --help", dir);
  EXPECT_EQ(serve.status, 0);
  for (const char* option : {"--bind", "--port", "--token", "--config"})
    EXPECT_NE(serve.out.find(option), std::string::npos) << option;
  const Output client = runCommand(std::string(VS_CLIENT_PATH) + " --help", dir);
  EXPECT_EQ(client.status, 0);
  for (const char* option :
       {"--token", "--dataset", "--orbit", "--size", "--out", "--bench", "--json"})
    EXPECT_NE(client.out.find(option), std::string::npos) << option;
}

}  // namespace
