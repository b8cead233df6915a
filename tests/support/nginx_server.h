// A real nginx for the HTTP tests (issue 13): started by the test on a free
// loopback port with a generated config in its own directory (pid, logs and
// temp paths inside it; no system service, no root-owned state), serving one
// directory read-only. Header-only, no volstream code.
//
//   NginxServer nginx(dir / "nginx", dir / "www", "location = /denied.vbs { return 403; }");
//   nginx.start();                       // throws when nginx is missing or fails
//   auto store = Store::open(nginx.url("head.vbs"));
//   nginx.stop(); nginx.start();         // the same port again
//   nginx.requestCount();                // lines in the access log
//
// As a reverse proxy: nginx.useHttpConfig(text) replaces the file server with
// `text` (upstream and server blocks; `@PORT@` is nginx's own port), as
// tests/cli/nginx_proxy_test.cpp does with config/nginx/volstream.conf.
//
// nginx runs with `master_process off` (one process: stopping it closes every
// connection at once) and, when the test runs as root, `user root` (else its
// worker would be "nobody" and could not read the test's 0700 temp directory).
#pragma once

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

extern char** environ;

namespace volstream::testing {

/// The nginx binary: $VS_NGINX, else `nginx` on PATH, else /usr/sbin/nginx;
/// empty when there is none.
inline std::string findNginx() {
  if (const char* v = std::getenv("VS_NGINX"); v && *v) return v;
  std::vector<std::string> dirs;
  if (const char* path = std::getenv("PATH")) {
    std::stringstream ss(path);
    for (std::string d; std::getline(ss, d, ':');) dirs.push_back(d);
  }
  dirs.push_back("/usr/sbin");
  for (const std::string& d : dirs) {
    const std::string candidate = d + "/nginx";
    if (::access(candidate.c_str(), X_OK) == 0) return candidate;
  }
  return {};
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
inline std::uint16_t freeLoopbackPort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("socket() failed");
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    ::close(fd);
    throw std::runtime_error("cannot bind a loopback port");
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

/// Writes a self-signed certificate for 127.0.0.1 (subjectAltName IP) and its
/// key with the openssl command; throws when that fails.
inline void makeSelfSignedCertificate(const std::filesystem::path& certificate,
                                      const std::filesystem::path& key) {
  const std::string cmd =
      "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=127.0.0.1 "
      "-addext subjectAltName=IP:127.0.0.1 -keyout '" +
      key.string() + "' -out '" + certificate.string() + "' >/dev/null 2>&1";
  if (std::system(cmd.c_str()) != 0)
    throw std::runtime_error("openssl could not make a test certificate (is openssl installed?)");
}

class NginxServer {
 public:
  /// `dir`: nginx's own directory (created; config, pid, logs, temp paths);
  /// `root`: the directory it serves; `extraServerConfig`: directives added to
  /// the server block (locations that deny, return statuses, turn off ETags).
  NginxServer(std::filesystem::path dir, std::filesystem::path root,
              std::string extraServerConfig = "")
      : dir_(std::move(dir)), root_(std::move(root)), extra_(std::move(extraServerConfig)) {}
  ~NginxServer() { stop(); }
  NginxServer(const NginxServer&) = delete;
  NginxServer& operator=(const NginxServer&) = delete;

  /// Starts nginx (on the port of the last start, if any) and waits until it
  /// accepts connections. Throws std::runtime_error with the reason (nginx not
  /// installed, bad config, port taken) and the tail of its error log.
  void start() {
    if (pid_ > 0) return;
    const std::string nginx = findNginx();
    if (nginx.empty())
      throw std::runtime_error(
          "nginx not found (install the Debian package 'nginx', or set VS_NGINX)");
    std::filesystem::create_directories(dir_ / "tmp");
    for (int attempt = 0; attempt < 5; ++attempt) {
      // A restart keeps its port: clients look for the server where it was.
      if (!everStarted_) port_ = freeLoopbackPort();
      writeConfig();
      const std::string prefix = dir_.string() + "/";
      const std::string conf = (dir_ / "nginx.conf").string();
      const std::string errLog = (dir_ / "error.log").string();
      std::vector<std::string> args = {nginx, "-p", prefix, "-e",         errLog,
                                       "-c",  conf, "-g",   "daemon off;"};
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      posix_spawn_file_actions_t actions;
      posix_spawn_file_actions_init(&actions);
      const std::string out = (dir_ / "stdout.log").string();
      posix_spawn_file_actions_addopen(&actions, 1, out.c_str(), O_WRONLY | O_CREAT | O_APPEND,
                                       0644);
      posix_spawn_file_actions_adddup2(&actions, 1, 2);
      pid_t pid = 0;
      const int rc = ::posix_spawn(&pid, nginx.c_str(), &actions, nullptr, argv.data(), environ);
      posix_spawn_file_actions_destroy(&actions);
      if (rc != 0) throw std::runtime_error("cannot start " + nginx + ": " + std::strerror(rc));
      pid_ = pid;
      if (waitUntilAccepting()) {
        everStarted_ = true;
        return;
      }
      // Exited (the port was taken meanwhile?) or never listened: try again.
      reap(std::chrono::milliseconds(0));
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    throw std::runtime_error("nginx did not start: " + errorLogTail());
  }

  /// Stops nginx (SIGTERM: fast shutdown, every connection closed; SIGKILL after
  /// 3 s) and waits for it to exit. No-op when not running.
  void stop() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGTERM);
    reap(std::chrono::milliseconds(3000));
  }

  void restart() {
    stop();
    start();
  }

  /// From the next start on, `text` (directives of the http context: e.g.
  /// upstream and server blocks, config/nginx/volstream.conf) replaces the
  /// server block that serves `root`; every `@PORT@` in it becomes the port
  /// this nginx owns (port(), url(), the start's wait for it to accept).
  void useHttpConfig(std::string text) { httpConfig_ = std::move(text); }

  /// Serve https (and HTTP/2) with this certificate and key from the next
  /// start on; see makeSelfSignedCertificate.
  void enableTls(std::filesystem::path certificate, std::filesystem::path key) {
    certificate_ = std::move(certificate);
    key_ = std::move(key);
  }

  bool running() const { return pid_ > 0; }
  std::uint16_t port() const { return port_; }
  /// "http://127.0.0.1:PORT/<file>" (https:// with TLS).
  std::string url(const std::string& file) const {
    return std::string(certificate_.empty() ? "http" : "https") +
           "://127.0.0.1:" + std::to_string(port_) + "/" + file;
  }

  /// The access log's lines, one per request nginx finished: `METHOD URI
  /// PROTOCOL STATUS "RANGE" BYTES "AUTHORIZATION" CONNECTION UPSTREAM "ARGS"`
  /// (UPSTREAM: the proxied-to addresses, "-" when not proxied).
  /// The access log's lines. nginx logs a request just after its last byte is
  /// sent, so a client can see its response before the line exists: this
  /// waits up to `timeout` for at least `atLeast` lines.
  std::vector<std::string> accessLog(
      std::size_t atLeast = 0,
      std::chrono::milliseconds timeout = std::chrono::milliseconds(2000)) const {
    const auto until = std::chrono::steady_clock::now() + timeout;
    std::vector<std::string> lines = readAccessLog();
    while (lines.size() < atLeast && std::chrono::steady_clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
      lines = readAccessLog();
    }
    return lines;
  }
  /// The last logged line containing `needle`, waiting up to `timeout` for
  /// it; empty if none appears.
  std::string awaitLogLine(std::string_view needle, std::chrono::milliseconds timeout =
                                                        std::chrono::milliseconds(2000)) const {
    const auto until = std::chrono::steady_clock::now() + timeout;
    for (;;) {
      const auto lines = readAccessLog();
      for (auto it = lines.rbegin(); it != lines.rend(); ++it)
        if (it->find(needle) != std::string::npos) return *it;
      if (std::chrono::steady_clock::now() >= until) return {};
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
  /// Requests in the access log; waits up to `timeout` for at least `atLeast`
  /// of them.
  std::size_t requestCount(std::size_t atLeast = 0, std::chrono::milliseconds timeout =
                                                        std::chrono::milliseconds(1000)) const {
    return accessLog(atLeast, timeout).size();
  }
  /// Empties the access log (nginx appends with O_APPEND, so truncating is safe).
  void clearAccessLog() const { std::ofstream(dir_ / "access.log", std::ios::trunc); }
  /// Empties the access log once the `answered` requests made since the last
  /// clear are in it: their lines are written after their responses, so a
  /// plain clear right after them can miss a line that then lands in the next
  /// log.
  void clearAccessLogAfter(std::size_t answered) const {
    accessLog(answered);
    clearAccessLog();
  }

  std::string errorLogTail() const {
    std::ifstream f(dir_ / "error.log");
    std::string all((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    std::ifstream o(dir_ / "stdout.log");
    all += std::string((std::istreambuf_iterator<char>(o)), std::istreambuf_iterator<char>());
    return all.size() > 2000 ? all.substr(all.size() - 2000) : all;
  }

 private:
  std::vector<std::string> readAccessLog() const {
    std::vector<std::string> lines;
    std::ifstream f(dir_ / "access.log");
    for (std::string line; std::getline(f, line);)
      if (!line.empty()) lines.push_back(line);
    return lines;
  }

  void writeConfig() const {
    const std::string d = dir_.string();
    std::ofstream c(dir_ / "nginx.conf", std::ios::trunc);
    if (::geteuid() == 0) c << "user root;\n";
    c << "master_process off;\n"
         "worker_processes 1;\n"
         "pid "
      << d << "/nginx.pid;\n"
      << "error_log " << d << "/error.log info;\n"
      << "events { worker_connections 512; }\n"
         "http {\n"
         "  log_format vs '$request_method $uri $server_protocol $status \"$http_range\" "
         "$body_bytes_sent \"$http_authorization\" $connection $upstream_addr \"$args\"';\n"
      << "  access_log " << d << "/access.log vs;\n"
      << "  client_body_temp_path " << d << "/tmp/body;\n"
      << "  proxy_temp_path " << d << "/tmp/proxy;\n"
      << "  fastcgi_temp_path " << d << "/tmp/fastcgi;\n"
      << "  uwsgi_temp_path " << d << "/tmp/uwsgi;\n"
      << "  scgi_temp_path " << d << "/tmp/scgi;\n"
      << "  default_type application/octet-stream;\n"
         "  sendfile on;\n"
         "  keepalive_timeout 60s;\n"
         "  keepalive_requests 100000;\n";
    if (!httpConfig_.empty()) {
      std::string text = httpConfig_;
      const std::string port = std::to_string(port_);
      for (auto at = text.find("@PORT@"); at != std::string::npos; at = text.find("@PORT@", at))
        text.replace(at, 6, port);
      c << text << "\n}\n";
      if (!c) throw std::runtime_error("cannot write " + (dir_ / "nginx.conf").string());
      return;
    }
    c << "  server {\n"
         "    listen 127.0.0.1:"
      << port_ << (certificate_.empty() ? "" : " ssl http2") << ";\n";
    if (!certificate_.empty())
      c << "    ssl_certificate " << certificate_.string() << ";\n"
        << "    ssl_certificate_key " << key_.string() << ";\n";
    c << "    root " << root_.string() << ";\n"
      << "    " << extra_ << "\n"
      << "  }\n"
         "}\n";
    if (!c) throw std::runtime_error("cannot write " + (dir_ / "nginx.conf").string());
  }

  bool waitUntilAccepting() {
    const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (std::chrono::steady_clock::now() < until) {
      int status = 0;
      if (::waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return false;
      }
      const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
      a.sin_port = htons(port_);
      const bool ok = ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
      ::close(fd);
      if (ok) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return false;
  }

  void reap(std::chrono::milliseconds grace) {
    if (pid_ <= 0) return;
    const auto until = std::chrono::steady_clock::now() + grace;
    for (;;) {
      int status = 0;
      const pid_t r = ::waitpid(pid_, &status, WNOHANG);
      if (r == pid_ || r < 0) break;
      if (std::chrono::steady_clock::now() >= until) {
        ::kill(pid_, SIGKILL);
        ::waitpid(pid_, &status, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
    pid_ = -1;
  }

  std::filesystem::path dir_, root_;
  std::string extra_;
  std::string httpConfig_;
  std::filesystem::path certificate_, key_;
  std::uint16_t port_ = 0;
  bool everStarted_ = false;
  pid_t pid_ = -1;
};

}  // namespace volstream::testing
