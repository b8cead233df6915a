// Several render servers behind nginx (issue 13 item 4), with the shipped
// config/nginx/volstream.conf as it is (only its three loopback addresses are
// replaced by free ports): two `volstream serve` processes reading one store
// over HTTP from a second nginx, 8 `volstream-client` viewers through the
// proxy; one server is SIGKILLed mid-orbit and every viewer must get its
// frames again, from the other server.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "child_process.h"
#include "cli_testing.h"
#include "nginx_server.h"
#include "test_dir.h"

namespace {

using namespace std::chrono_literals;
using volstream::testing::ChildProcess;
using volstream::testing::NginxServer;
using volstream::testing::TestDir;

std::string readText(const std::string& path) {
  std::ifstream f(path);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

// `text` without its comment lines (the template's comments name the same
// addresses as its directives).
std::string withoutComments(const std::string& text) {
  std::stringstream in(text);
  std::string out;
  for (std::string line; std::getline(in, line);) {
    const auto first = line.find_first_not_of(" \t");
    if (first != std::string::npos && line[first] == '#') continue;
    out += line + "\n";
  }
  return out;
}

// Replaces the one occurrence of `from` in `text`; false when there is not
// exactly one (the template changed: keep this test in step).
bool replaceOnce(std::string& text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  if (at == std::string::npos || text.find(from, at + 1) != std::string::npos) return false;
  text.replace(at, from.size(), to);
  return true;
}

// A plain HTTP/1.0 GET of `target` on 127.0.0.1:port; the status line, or
// empty when the connection fails.
std::string httpGetStatus(std::uint16_t port, const std::string& target) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(port);
  std::string response;
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0) {
    const std::string request = "GET " + target + " HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n";
    if (::send(fd, request.data(), request.size(), MSG_NOSIGNAL) == ssize_t(request.size())) {
      char buf[4096];
      for (ssize_t n; (n = ::recv(fd, buf, sizeof buf, 0)) > 0;) response.append(buf, size_t(n));
    }
  }
  ::close(fd);
  return response.substr(0, response.find("\r\n"));
}

// The proxy's access log: for each `/ws` or `/api/health` request with
// `?dataset=NAME`, NAME -> the upstream addresses nginx tried, in order.
std::multimap<std::string, std::string> upstreamsByDataset(const NginxServer& proxy,
                                                           const std::string& uri) {
  std::multimap<std::string, std::string> m;
  for (const std::string& line : proxy.accessLog()) {
    if (line.find(" " + uri + " ") == std::string::npos) continue;
    const auto q = line.rfind("\"dataset=");
    const auto sp = line.rfind(' ', q);
    const auto before = line.rfind(' ', sp - 1);
    if (q == std::string::npos || sp == std::string::npos || before == std::string::npos) continue;
    const std::string name = line.substr(q + 9, line.find('"', q + 9) - q - 9);
    m.emplace(name, line.substr(before + 1, sp - before - 1));
  }
  return m;
}

// upstreamsByDataset(proxy, uri) once `done` holds for it, or after `timeout`
// (nginx writes a line after its response, a WebSocket's when it closes).
template <typename Done>
std::multimap<std::string, std::string> upstreamsByDatasetOnce(const NginxServer& proxy,
                                                               const std::string& uri, Done done,
                                                               std::chrono::milliseconds timeout) {
  auto m = upstreamsByDataset(proxy, uri);
  for (const auto until = std::chrono::steady_clock::now() + timeout;
       !done(m) && std::chrono::steady_clock::now() < until; m = upstreamsByDataset(proxy, uri))
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  return m;
}

TEST(NginxProxy, EightViewersOnTwoServersGetFramesAgainAfterOneServerIsKilled) {
  TestDir dir;
  const auto www = dir.path() / "www";
  std::filesystem::create_directories(www);
  const std::string local = (www / "phantom.vbs").string();
  const auto built = volstream::testing::runCommand(
      std::string(VS_CLI_PATH) + " build phantom:shepp-logan:48x48x48:u8 --brick 16 -q -o " + local,
      dir);
  ASSERT_EQ(built.status, 0) << built.err;
  // The store host: both servers read the one store over HTTP.
  NginxServer stores(dir.path() / "stores", www);
  stores.start();  // throws (the test fails) when nginx is missing

  const std::vector<std::string> names = {"alpha", "bravo", "charlie", "delta",
                                          "echo",  "fox",   "golf",    "hotel"};
  std::vector<std::uint16_t> ports = {volstream::testing::freeLoopbackPort(),
                                      volstream::testing::freeLoopbackPort()};
  while (ports[1] == ports[0]) ports[1] = volstream::testing::freeLoopbackPort();
  std::vector<std::unique_ptr<ChildProcess>> servers;
  for (int s = 0; s < 2; ++s) {
    std::vector<std::string> argv = {VS_CLI_PATH, "serve", "--port", std::to_string(ports[s])};
    for (const std::string& name : names) argv.push_back(name + "=" + stores.url("phantom.vbs"));
    servers.push_back(std::make_unique<ChildProcess>(argv, dir.file("serve" + std::to_string(s))));
    const std::string url = servers.back()->readLine();
    ASSERT_EQ(url, "http://127.0.0.1:" + std::to_string(ports[s]) + "/")
        << readText(dir.file("serve" + std::to_string(s)));
  }
  const std::string upstream[2] = {"127.0.0.1:" + std::to_string(ports[0]),
                                   "127.0.0.1:" + std::to_string(ports[1])};

  // The proxy, from the template.
  std::string conf =
      withoutComments(readText(std::string(VS_SOURCE_DIR) + "/config/nginx/volstream.conf"));
  for (const char* directive :
       {"hash $arg_dataset consistent;", "proxy_http_version 1.1;",
        "proxy_set_header Upgrade $http_upgrade;", "proxy_read_timeout 1h;", "max_fails=1",
        "fail_timeout=", "proxy_next_upstream error timeout"})
    ASSERT_NE(conf.find(directive), std::string::npos) << directive;
  ASSERT_TRUE(replaceOnce(conf, "127.0.0.1:8080", "127.0.0.1:@PORT@")) << "listen 127.0.0.1:8080";
  ASSERT_TRUE(replaceOnce(conf, "127.0.0.1:8081", upstream[0])) << "server 127.0.0.1:8081";
  ASSERT_TRUE(replaceOnce(conf, "127.0.0.1:8082", upstream[1])) << "server 127.0.0.1:8082";
  NginxServer proxy(dir.path() / "proxy", www);
  proxy.useHttpConfig(conf);
  proxy.start();
  const std::string proxyUrl = "http://127.0.0.1:" + std::to_string(proxy.port()) + "/";

  // Spreading: 40 dataset names, each asked twice, go to both servers, each
  // name always to the same one (2^-39 that all 40 hash to one server).
  for (int round = 0; round < 2; ++round)
    for (int i = 0; i < 40; ++i)
      EXPECT_EQ(httpGetStatus(proxy.port(), "/api/health?dataset=d" + std::to_string(i)),
                "HTTP/1.1 200 OK");
  proxy.requestCount(80);
  const auto health = upstreamsByDataset(proxy, "/api/health");
  ASSERT_EQ(health.size(), 80u);
  std::set<std::string> used;
  for (auto it = health.begin(); it != health.end(); ++it) {
    used.insert(it->second);
    EXPECT_EQ(it->second, health.find(it->first)->second) << it->first << " moved";
  }
  EXPECT_EQ(used, (std::set<std::string>{upstream[0], upstream[1]}));
  proxy.clearAccessLog();

  // 8 viewers through the proxy, one per dataset.
  constexpr int kViews = 6;
  std::vector<std::unique_ptr<ChildProcess>> clients;
  for (std::size_t c = 0; c < names.size(); ++c)
    clients.push_back(std::make_unique<ChildProcess>(
        std::vector<std::string>{VS_CLIENT_PATH, proxyUrl, "--dataset", names[c], "--orbit",
                                 std::to_string(kViews), "--size", "48", "48", "--reconnect", "30",
                                 "--timeout", "30"},
        dir.file("client" + std::to_string(c))));
  // Every viewer has its first two views, then the busier server dies.
  for (std::size_t c = 0; c < clients.size(); ++c)
    for (int v = 0; v < 2; ++v) {
      const std::string line = clients[c]->readLine();
      ASSERT_EQ(line.rfind("view ", 0), 0u)
          << names[c] << ": " << line << readText(dir.file("client" + std::to_string(c)));
    }
  // Which server holds each session: nginx logs a WebSocket request only when
  // it ends, so ask the hash the same question with a plain request (the
  // same $arg_dataset, both servers up: the same server). The log is not
  // cleared here: a viewer alone on its server may already have finished its
  // orbit, and its session's line must stay for the check at the end.
  for (const std::string& name : names)
    EXPECT_EQ(httpGetStatus(proxy.port(), "/api/health?dataset=" + name), "HTTP/1.1 200 OK");
  std::map<std::string, std::string> serverOf;  // dataset -> upstream of its session
  for (const auto& [name, addr] : upstreamsByDatasetOnce(
           proxy, "/api/health", [&](const auto& m) { return m.size() >= names.size(); }, 2s))
    serverOf.emplace(name, addr);
  ASSERT_EQ(serverOf.size(), names.size());
  const auto onFirst = std::count_if(serverOf.begin(), serverOf.end(),
                                     [&](const auto& e) { return e.second == upstream[0]; });
  const int victim = onFirst * 2 >= std::int64_t(names.size()) ? 0 : 1;
  std::printf("[ info ] sessions per server: %s %lld, %s %lld; killing %s\n", upstream[0].c_str(),
              (long long)onFirst, upstream[1].c_str(), (long long)(names.size() - onFirst),
              upstream[victim].c_str());
  const auto killed = std::chrono::steady_clock::now();
  EXPECT_EQ(servers[std::size_t(victim)]->stop(SIGKILL), -1);

  // Every viewer finishes its orbit; those of the dead server after exactly
  // one reconnection, through the proxy, to the other server.
  double slowestRecovery = 0;
  for (std::size_t c = 0; c < clients.size(); ++c) {
    std::vector<std::string> lines;
    for (std::string line; !(line = clients[c]->readLine()).empty();) lines.push_back(line);
    const std::string err = readText(dir.file("client" + std::to_string(c)));
    ASSERT_EQ(clients[c]->wait(30s), 0) << names[c] << ": " << err;
    slowestRecovery =
        std::max(slowestRecovery,
                 std::chrono::duration<double>(std::chrono::steady_clock::now() - killed).count());
    EXPECT_EQ(std::count_if(lines.begin(), lines.end(),
                            [](const std::string& l) { return l.rfind("view ", 0) == 0; }),
              kViews - 2)
        << names[c];
    ASSERT_FALSE(lines.empty());
    const bool moved = serverOf[names[c]] == upstream[victim];
    EXPECT_EQ(lines.back().find("1 reconnection(s)") != std::string::npos, moved)
        << names[c] << " (" << (moved ? "on the killed server" : "on the survivor")
        << "): " << lines.back() << "\n"
        << err;
  }
  // The reconnected sessions were accepted by the survivor: the proxy logged
  // the broken-off session (the killed server) and the new one (the survivor,
  // after a refused try of the dead one unless it was already marked down).
  // nginx writes a WebSocket's line when the connection closes, which can be
  // after the client process has exited: wait (up to 5 s) for all of them.
  const auto reachedSurvivor = [&](const std::multimap<std::string, std::string>& sessions,
                                   const std::string& name) {
    const auto [first, last] = sessions.equal_range(name);
    return std::any_of(first, last, [&](const auto& e) {
      return e.second.find(upstream[1 - victim]) != std::string::npos;
    });
  };
  const auto sessions = upstreamsByDatasetOnce(
      proxy, "/ws",
      [&](const auto& m) {
        return std::all_of(names.begin(), names.end(),
                           [&](const std::string& n) { return reachedSurvivor(m, n); });
      },
      5s);
  for (const std::string& name : names)
    EXPECT_TRUE(reachedSurvivor(sessions, name))
        << name << " has no session on " << upstream[1 - victim];
  std::printf("[ info ] all %zu viewers done %.1f s after the kill\n", clients.size(),
              slowestRecovery);
  EXPECT_EQ(servers[std::size_t(1 - victim)]->stop(SIGTERM), 0);
}

}  // namespace
