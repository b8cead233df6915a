// `volstream info | verify | extract` on an http:// store served by a real
// nginx (issue 13; tests/support/nginx_server.h): the same output and bytes as
// for the local file, and a one-line error for a missing object.
#include <algorithm>
#include <filesystem>
#include <string>
#include <utility>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "cli_testing.h"
#include "nginx_server.h"
#include "test_dir.h"

namespace {

using volstream::testing::RunResult;

RunResult run(const std::string& args, const volstream::testing::TestDir& dir) {
  return volstream::testing::runCommand(std::string(VS_CLI_PATH) + " " + args, dir);
}

// `text` with every `from` replaced by `to`.
std::string replaceAll(std::string text, const std::string& from, const std::string& to) {
  for (std::size_t at = text.find(from); at != std::string::npos;
       at = text.find(from, at + to.size()))
    text.replace(at, from.size(), to);
  return text;
}

TEST(HttpCli, InfoVerifyAndExtractOfAUrlMatchTheLocalFile) {
  volstream::testing::TestDir dir;
  const auto www = dir.path() / "www";
  std::filesystem::create_directories(www);
  const std::string local = (www / "sl.vbs").string();
  ASSERT_EQ(run("build phantom:shepp-logan:40x36x30:u16 --brick 8 -q -o " + local, dir).status, 0);
  volstream::testing::NginxServer nginx(dir.path() / "nginx", www);
  nginx.start();  // throws (the test fails) when nginx is missing
  const std::string url = nginx.url("sl.vbs");

  for (const char* command : {"info", "info --json", "verify"}) {
    const RunResult a = run(std::string(command) + " " + local, dir);
    const RunResult b = run(std::string(command) + " " + url, dir);
    ASSERT_EQ(a.status, 0) << a.err;
    ASSERT_EQ(b.status, 0) << command << ": " << b.err;
    EXPECT_EQ(replaceAll(b.out, url, local), a.out) << command;
  }
  const RunResult j = run("info --json " + url, dir);
  EXPECT_EQ(nlohmann::json::parse(j.out)["path"], url);

  ASSERT_EQ(run("extract " + local + " --level 1 -o " + dir.file("a.raw"), dir).status, 0);
  const RunResult e = run("extract " + url + " --level 1 -o " + dir.file("b.raw"), dir);
  ASSERT_EQ(e.status, 0) << e.err;
  EXPECT_EQ(volstream::testing::readBytes(dir.file("b.raw")),
            volstream::testing::readBytes(dir.file("a.raw")));
}

// `volstream render` draws the same image from the URL as from the file: the
// PNG files are the same bytes (an orbit of two views, and one MIP frame).
TEST(HttpCli, RenderOfAUrlWritesTheSamePngBytesAsOfTheLocalFile) {
  volstream::testing::TestDir dir;
  const auto www = dir.path() / "www";
  std::filesystem::create_directories(www);
  const std::string local = (www / "ml.vbs").string();
  ASSERT_EQ(run("build phantom:marschner-lobb:40x40x40:u8 --brick 16 -q -o " + local, dir).status,
            0);
  volstream::testing::NginxServer nginx(dir.path() / "nginx", www);
  nginx.start();
  const std::string url = nginx.url("ml.vbs");
  const std::string out = dir.file("out");
  std::filesystem::create_directories(out);
  for (const auto& [name, store] : {std::pair{"local", local}, std::pair{"http", url}}) {
    const RunResult o =
        run("render " + store + " --size 64 48 --orbit 2 -o " + out + "/" + name, dir);
    ASSERT_EQ(o.status, 0) << name << ": " << o.err;
    const RunResult m =
        run("render " + store + " --size 40 40 --mode mip -o " + out + "/" + name + ".png", dir);
    ASSERT_EQ(m.status, 0) << name << ": " << m.err;
  }
  for (const std::string file : {"local/frame_0000.png", "local/frame_0001.png", "local.png"}) {
    std::string other = file;
    other.replace(0, 5, "http");
    const auto a = volstream::testing::readBytes(out + "/" + file);
    ASSERT_GT(a.size(), 100u) << file;
    EXPECT_EQ(volstream::testing::readBytes(out + "/" + other), a) << other;
  }
  const auto log = nginx.accessLog();
  EXPECT_TRUE(std::any_of(log.begin(), log.end(), [](const std::string& l) {
    return l.find(" 206 \"bytes=") != std::string::npos;
  }));
}

TEST(HttpCli, AMissingUrlIsAOneLineErrorNamingIt) {
  volstream::testing::TestDir dir;
  std::filesystem::create_directories(dir.path() / "www");
  volstream::testing::NginxServer nginx(dir.path() / "nginx", dir.path() / "www");
  nginx.start();
  const std::string url = nginx.url("absent.vbs");
  for (const char* command : {"info", "verify -q"}) {
    const RunResult r = run(std::string(command) + " " + url, dir);
    EXPECT_NE(r.status, 0);
    EXPECT_EQ(r.err.rfind("error: ", 0), 0u) << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
    EXPECT_NE(r.err.find(url + ": cannot open: not found (HTTP 404)"), std::string::npos) << r.err;
  }
}

}  // namespace
