// http_bench: a store read over HTTP from nginx with object-store latency
// (issue 13 item 3) against the same store read from its local file. Builds a
// phantom store, serves it with a real nginx on loopback
// (tests/support/nginx_server.h) and puts a delaying TCP forwarder between
// volstream's HTTP source and nginx (this kernel has no netem): each chunk is
// held RTT/2 in each direction, and a new connection's first request waits one
// RTT more, as a TCP handshake would. The delay the forwarder really adds is
// measured with keep-alive pings (median of 20) and printed beside the target.
//
// For each source: time to open the store, time to the first frame and to the
// first complete frame of one view (512x512 by default, the renderer with its
// CPU cache and asynchronous loader threads, as the server runs it), bricks
// loaded and bricks/s over the time to complete, HTTP requests, body bytes and
// bytes on the wire (both directions, headers included).
//
// Each HTTP row runs with coalescing of adjacent bricks into one request off
// (HttpOptions::coalesceMaxBytes = 0: one Range GET per brick) and on (the
// defaults: gaps up to 64 KiB, 1 MiB per request), or as --coalesce says.
//
//   http_bench [--spec phantom:marschner-lobb:256x256x256:u8] [--brick 32]
//              [--size 512] [--rtt 0,20,80] [--loaders 2,8] [--coalesce off,on]
//              [--store FILE]
//
// --store serves an existing store (linked into nginx's root, not rebuilt)
// instead of building --spec: the 32 GiB phantom takes minutes to build, so it
// is built once with `volstream build` and measured as often as needed.
//
// Not a test; prints a table and a summary line.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <memory>
#include <mutex>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/builder.h>
#include <volstream/brickstore/byte_source.h>
#include <volstream/brickstore/http_source.h>
#include <volstream/brickstore/phantom.h>
#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/render/camera.h>
#include <volstream/render/gl_context.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/renderer.h>
#include <volstream/render/transfer_function.h>

#include "bench_support.h"
#include "nginx_server.h"

namespace {

namespace bs = volstream::brickstore;
namespace vr = volstream::render;
using volstream::testing::BenchClock;
using volstream::testing::secondsSince;
using namespace std::chrono_literals;

// ---------------------------------------------------------------- forwarder

// A TCP forwarder on a loopback port to 127.0.0.1:target that delays every
// byte by `oneWay` in each direction. One thread per direction of each
// connection: it reads whatever arrives, stamps it due at arrival + oneWay,
// and writes each chunk when it is due, reading on meanwhile (poll with the
// time to the next due chunk), so a stream keeps its bandwidth and only gains
// latency. The client-to-server direction of a new connection starts no
// earlier than accept + 2 * oneWay (the handshake's round trip).
class DelayForwarder {
 public:
  DelayForwarder(std::uint16_t target, std::chrono::microseconds oneWay)
      : target_(target), oneWay_(oneWay) {
    listen_ = ::socket(AF_INET, SOCK_STREAM, 0);
    const int one = 1;
    ::setsockopt(listen_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in a = loopback(0);
    socklen_t len = sizeof a;
    if (::bind(listen_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::listen(listen_, 64) != 0 ||
        ::getsockname(listen_, reinterpret_cast<sockaddr*>(&a), &len) != 0)
      throw std::runtime_error("forwarder: cannot listen on loopback");
    port_ = ntohs(a.sin_port);
    acceptor_ = std::thread([this] { acceptLoop(); });
  }
  ~DelayForwarder() {
    stopping_ = true;
    ::shutdown(listen_, SHUT_RDWR);
    acceptor_.join();
    ::close(listen_);
    std::vector<std::thread> threads;
    {
      std::lock_guard lock(mutex_);
      for (const int fd : open_) ::shutdown(fd, SHUT_RDWR);
      threads.swap(threads_);
    }
    for (auto& t : threads) t.join();
  }
  DelayForwarder(const DelayForwarder&) = delete;
  DelayForwarder& operator=(const DelayForwarder&) = delete;

  std::uint16_t port() const { return port_; }
  std::uint64_t bytesUp() const { return up_; }      ///< client -> server
  std::uint64_t bytesDown() const { return down_; }  ///< server -> client
  std::uint64_t connections() const { return connections_; }

 private:
  static sockaddr_in loopback(std::uint16_t port) {
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = htons(port);
    return a;
  }

  struct Connection {
    int client = -1, server = -1;
    std::atomic<int> live{2};  // directions still running; the last closes both
    ~Connection() {
      ::close(client);
      ::close(server);
    }
  };

  void acceptLoop() {
    while (!stopping_) {
      const int client = ::accept(listen_, nullptr, nullptr);
      if (client < 0) {
        if (stopping_) return;
        continue;
      }
      const auto accepted = BenchClock::now();
      const int server = ::socket(AF_INET, SOCK_STREAM, 0);
      const sockaddr_in a = loopback(target_);
      if (::connect(server, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) {
        ::close(server);
        ::close(client);
        continue;
      }
      const int one = 1;
      ::setsockopt(client, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
      ::setsockopt(server, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
      auto c = std::make_shared<Connection>();
      c->client = client;
      c->server = server;
      ++connections_;
      std::lock_guard lock(mutex_);
      open_.push_back(client);
      open_.push_back(server);
      threads_.emplace_back(
          [this, c, accepted] { relay(c, c->client, c->server, accepted + 2 * oneWay_, up_); });
      threads_.emplace_back(
          [this, c, accepted] { relay(c, c->server, c->client, accepted, down_); });
    }
  }

  // Copies `from` to `to`, each chunk no earlier than max(its arrival, notBefore)
  // + oneWay.
  void relay(const std::shared_ptr<Connection>& c, int from, int to,
             BenchClock::time_point notBefore, std::atomic<std::uint64_t>& counter) {
    struct Chunk {
      BenchClock::time_point due;
      std::vector<char> bytes;
    };
    std::deque<Chunk> pending;
    bool eof = false, failed = false;
    std::vector<char> buf(256 * 1024);
    while (!failed && !(eof && pending.empty())) {
      int timeoutMs = -1;
      if (!pending.empty()) {
        const auto wait = pending.front().due - BenchClock::now();
        timeoutMs = int(std::max<std::int64_t>(
            0, std::chrono::duration_cast<std::chrono::microseconds>(wait).count() / 1000));
      }
      pollfd p{from, short(eof ? 0 : POLLIN), 0};
      // Sub-millisecond waits: sleep precisely rather than round to 0 or 1 ms.
      if (!pending.empty() && timeoutMs == 0) {
        std::this_thread::sleep_until(pending.front().due);
      } else if (::poll(&p, 1, eof ? std::max(timeoutMs, 0) : timeoutMs) < 0 && errno != EINTR) {
        failed = true;
        break;
      }
      if (!eof && (p.revents & (POLLIN | POLLHUP | POLLERR))) {
        const ssize_t n = ::recv(from, buf.data(), buf.size(), 0);
        if (n > 0) {
          const auto now = BenchClock::now();
          pending.push_back({std::max(now, notBefore) + oneWay_, {buf.begin(), buf.begin() + n}});
        } else if (n == 0) {
          eof = true;
        } else if (errno != EINTR && errno != EAGAIN) {
          failed = true;
        }
      }
      while (!pending.empty() && pending.front().due <= BenchClock::now()) {
        const auto& b = pending.front().bytes;
        for (std::size_t sent = 0; sent < b.size();) {
          const ssize_t n = ::send(to, b.data() + sent, b.size() - sent, MSG_NOSIGNAL);
          if (n <= 0) {
            failed = true;
            break;
          }
          sent += std::size_t(n);
        }
        counter += b.size();
        pending.pop_front();
        if (failed) break;
      }
    }
    if (failed) {
      ::shutdown(from, SHUT_RDWR);
      ::shutdown(to, SHUT_RDWR);
    } else {
      ::shutdown(to, SHUT_WR);
    }
    // The last direction forgets the descriptors (the Connection closes them
    // when the threads let go of it), so that the destructor never shuts down
    // a descriptor number that was reused meanwhile.
    if (--c->live == 0) {
      std::lock_guard lock(mutex_);
      std::erase(open_, c->client);
      std::erase(open_, c->server);
    }
  }

  std::uint16_t target_ = 0, port_ = 0;
  std::chrono::microseconds oneWay_;
  int listen_ = -1;
  std::atomic<bool> stopping_{false};
  std::thread acceptor_;
  std::mutex mutex_;
  std::vector<std::thread> threads_;  // guarded by mutex_
  std::vector<int> open_;             // guarded by mutex_
  std::atomic<std::uint64_t> up_{0}, down_{0}, connections_{0};
};

// Median round trip (ms) of 20 keep-alive GETs of a one-byte file at 127.0.0.1:port.
double pingMs(std::uint16_t port, const std::string& file) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = htons(port);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    ::close(fd);
    throw std::runtime_error("ping: cannot connect");
  }
  const int one = 1;
  ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  const std::string request = "GET /" + file + " HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
  std::vector<double> ms;
  char buf[4096];
  for (int i = 0; i < 21; ++i) {
    const auto t0 = BenchClock::now();
    ::send(fd, request.data(), request.size(), MSG_NOSIGNAL);
    std::string response;
    // nginx's answer: headers and a one-byte body ("Content-Length: 1").
    while (response.find("\r\n\r\n") == std::string::npos ||
           response.size() < response.find("\r\n\r\n") + 5) {
      const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
      if (n <= 0) break;
      response.append(buf, std::size_t(n));
    }
    if (i > 0) ms.push_back(secondsSince(t0) * 1000.0);  // the first opens the connection
  }
  ::close(fd);
  return volstream::testing::median(ms);
}

// A ByteSource that counts the reads and bytes of another.
class CountingSource : public bs::ByteSource {
 public:
  explicit CountingSource(std::shared_ptr<const bs::ByteSource> inner) : inner_(std::move(inner)) {}
  const std::string& name() const override { return inner_->name(); }
  std::uint64_t size() const override { return inner_->size(); }
  std::string identity() const override { return inner_->identity(); }
  bs::ReadHints readHints() const override { return inner_->readHints(); }
  bs::IoResult readSome(std::uint64_t offset, std::span<std::byte> out) const override {
    const bs::IoResult r = inner_->readSome(offset, out);
    ++reads_;
    bytes_ += r.bytes;
    return r;
  }
  std::uint64_t reads() const { return reads_; }
  std::uint64_t bytes() const { return bytes_; }

 private:
  std::shared_ptr<const bs::ByteSource> inner_;
  mutable std::atomic<std::uint64_t> reads_{0}, bytes_{0};
};

struct Row {
  std::string label;
  std::string coalesce = "-";  // "off", "on", or "-" for the local file
  double measuredRttMs = NAN;
  int loaders = 0;
  double openMs = 0, firstMs = 0, firstCompleteness = 0, completeMs = NAN;
  int frames = 0;
  std::uint64_t bricks = 0;
  double bricksPerSecond = 0;
  std::uint64_t requests = 0, bodyBytes = 0, wireBytes = 0;
};

std::vector<int> parseList(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  for (std::string item; std::getline(ss, item, ',');) v.push_back(std::stoi(item));
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  std::string spec = "phantom:marschner-lobb:256x256x256:u8";
  int brick = 32, size = 512;
  std::vector<int> rtts = {0, 20, 80}, loaderCounts = {2, 8};
  std::vector<bool> coalesceModes = {false, true};
  std::string existingStore;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const bool hasValue = i + 1 < argc;
    if (a == "--spec" && hasValue) {
      spec = argv[++i];
    } else if (a == "--store" && hasValue) {
      existingStore = argv[++i];
    } else if (a == "--brick" && hasValue) {
      brick = std::atoi(argv[++i]);
    } else if (a == "--size" && hasValue) {
      size = std::atoi(argv[++i]);
    } else if (a == "--rtt" && hasValue) {
      rtts = parseList(argv[++i]);
    } else if (a == "--loaders" && hasValue) {
      loaderCounts = parseList(argv[++i]);
    } else if (a == "--coalesce" && hasValue) {
      coalesceModes.clear();
      std::stringstream ss(argv[++i]);
      for (std::string item; std::getline(ss, item, ',');) coalesceModes.push_back(item == "on");
    } else {
      std::fprintf(stderr,
                   "usage: http_bench [--spec PHANTOM] [--brick B] [--size PX] [--rtt 0,20,80] "
                   "[--loaders 2,8] [--coalesce off,on] [--store FILE]\n");
      return 2;
    }
  }
  try {
    const auto dir = std::filesystem::temp_directory_path() /
                     fmt::format("vs_http_bench_{}", static_cast<long>(::getpid()));
    std::filesystem::create_directories(dir / "www");
    struct Cleanup {
      std::filesystem::path d;
      ~Cleanup() {
        std::error_code ec;
        std::filesystem::remove_all(d, ec);
      }
    } cleanup{dir};
    const std::string local = (dir / "www" / "store.vbs").string();
    std::ofstream(dir / "www" / "ping") << "p";

    const auto codecs = volstream::codec::CodecRegistry::withBuiltins();
    const auto t0 = BenchClock::now();
    if (!existingStore.empty()) {
      std::filesystem::create_symlink(std::filesystem::absolute(existingStore), local);
      spec = existingStore;
    } else {
      auto source = bs::makePhantomSource(*bs::parsePhantomSpec(spec));
      bs::BuildOptions options;
      options.brickSize = std::uint32_t(brick);
      options.apron = 2;
      options.threads = int(std::max(1u, std::thread::hardware_concurrency()));
      bs::buildStore(*source, local, options, codecs);
    }
    const auto info = bs::Store::open(local);
    std::uint64_t stored = 0;
    for (std::uint32_t l = 0; l < info->header().levelCount; ++l)
      stored += info->level(int(l)).storedBricks;
    fmt::print(
        "store: {} {}^3 bricks, {} levels, {} stored bricks, {:.1f} MiB (built in {:.1f} s)\n",
        spec, brick, info->header().levelCount, stored, double(info->fileSize()) / 1048576.0,
        secondsSince(t0));

    volstream::testing::NginxServer nginx(dir / "nginx", dir / "www");
    nginx.start();
    vr::GlContext context;
    const vr::TransferFunctionPresets presets = vr::TransferFunctionPresets::builtin();
    const vr::TransferFunction* tf = presets.find("shepp-logan");
    if (!tf || spec.find("shepp-logan") == std::string::npos) tf = presets.find("grayscale");
    const vr::Camera camera = vr::orbitCamera(vr::worldBox(info->header()), 0, 1);
    fmt::print(
        "view: {}x{}, default orbit camera, {} TF; renderer: CPU cache 1 GiB, GPU budget "
        "512 MiB, asynchronous loaders; GL: {}\n",
        size, size, spec.find("shepp-logan") != std::string::npos ? "shepp-logan" : "grayscale",
        context.platformDescription());

    // Warm-up: the first renderer of the process compiles its shaders (Mesa
    // caches them), which would otherwise land in the first row's first frame.
    {
      vr::RenderSettings rs;
      rs.width = rs.height = 64;
      vr::Renderer warm(context, bs::Store::open(local), codecs);
      warm.render(camera, *tf, rs);
    }

    std::vector<Row> rows;
    auto measure = [&](Row row, const std::string& pathOrUrl, const DelayForwarder* fwd) {
      const std::uint64_t up0 = fwd ? fwd->bytesUp() : 0, down0 = fwd ? fwd->bytesDown() : 0;
      const auto start = BenchClock::now();
      std::shared_ptr<const bs::HttpSource> http;
      std::shared_ptr<const bs::ByteSource> inner;
      if (bs::isHttpUrl(pathOrUrl)) {
        bs::HttpOptions options;
        if (row.coalesce == "off") options.coalesceMaxBytes = 0;
        http = bs::openHttpSource(pathOrUrl, options);
        inner = http;
      } else {
        inner = bs::openFileSource(pathOrUrl);
      }
      auto counting = std::make_shared<CountingSource>(inner);
      const auto store = bs::Store::open(counting, codecs);
      row.openMs = secondsSince(start) * 1000.0;
      vr::RendererOptions ro;
      ro.gpuBudgetBytes = std::uint64_t{512} << 20;
      ro.cpuCacheBytes = std::uint64_t{1} << 30;
      ro.loaderThreads = row.loaders;
      ro.waitForBricks = false;
      vr::RenderSettings rs;
      rs.width = rs.height = size;
      vr::Renderer renderer(context, store, codecs, ro);
      const auto renderStart = BenchClock::now();
      while (secondsSince(renderStart) < 300.0) {
        const vr::Frame f = renderer.render(camera, *tf, rs);
        ++row.frames;
        row.bricks += f.stats.uploads;
        if (row.frames == 1) {
          row.firstMs = secondsSince(start) * 1000.0;
          row.firstCompleteness = f.stats.completeness;
        }
        if (f.stats.completeness >= 1.0) {
          row.completeMs = secondsSince(start) * 1000.0;
          break;
        }
      }
      row.bricksPerSecond = double(row.bricks) / secondsSince(renderStart);
      row.requests = http ? http->stats().requests : counting->reads();
      row.bodyBytes = http ? http->stats().bytesFetched : counting->bytes();
      row.wireBytes = fwd ? (fwd->bytesUp() - up0) + (fwd->bytesDown() - down0) : 0;
      rows.push_back(row);
      const Row& r = rows.back();
      fmt::print(stderr, "  {} ({} loaders, coalescing {}): open {:.1f} ms, complete {:.1f} ms\n",
                 r.label, r.loaders, r.coalesce, r.openMs, r.completeMs);
    };

    const double directPing = pingMs(nginx.port(), "ping");
    for (const int loaders : loaderCounts) {
      Row r;
      r.loaders = loaders;
      r.label = "local file";
      measure(r, local, nullptr);
      r.label = "nginx direct";
      r.measuredRttMs = 0;
      for (const bool on : coalesceModes) {
        r.coalesce = on ? "on" : "off";
        measure(r, nginx.url("store.vbs"), nullptr);
      }
      for (const int rtt : rtts) {
        DelayForwarder fwd(nginx.port(), std::chrono::microseconds(std::int64_t(rtt) * 500));
        Row d;
        d.loaders = loaders;
        d.label = fmt::format("nginx + {} ms RTT", rtt);
        d.measuredRttMs = pingMs(fwd.port(), "ping") - directPing;
        for (const bool on : coalesceModes) {
          d.coalesce = on ? "on" : "off";
          measure(d, fmt::format("http://127.0.0.1:{}/store.vbs", fwd.port()), &fwd);
        }
      }
    }

    fmt::print("direct nginx ping (keep-alive GET, median of 20): {:.3f} ms\n", directPing);
    fmt::print(
        "{:<18} {:>8} {:>7} {:>9} {:>8} {:>15} {:>11} {:>7} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8}\n",
        "source", "coalesce", "loaders", "added RTT", "open ms", "first ms (done)", "complete ms",
        "x local", "frames", "bricks", "bricks/s", "requests", "body MiB", "wire MiB");
    double localComplete = NAN;
    for (const Row& r : rows) {
      if (r.label == "local file") localComplete = r.completeMs;
      fmt::print(
          "{:<18} {:>8} {:>7} {:>9} {:>8.1f} {:>8.1f} ({:.2f}) {:>11.1f} {:>7.2f} {:>6} {:>6} "
          "{:>8.0f} {:>8} {:>8.2f} {:>8}\n",
          r.label, r.coalesce, r.loaders,
          std::isnan(r.measuredRttMs) ? std::string("-")
                                      : fmt::format("{:.2f} ms", r.measuredRttMs),
          r.openMs, r.firstMs, r.firstCompleteness, r.completeMs, r.completeMs / localComplete,
          r.frames, r.bricks, r.bricksPerSecond, r.requests, double(r.bodyBytes) / 1048576.0,
          r.wireBytes ? fmt::format("{:.2f}", double(r.wireBytes) / 1048576.0) : std::string("-"));
    }
    std::string summary;
    for (const Row& r : rows)
      if (r.label == "local file") {
        localComplete = r.completeMs;
      } else if (r.label == "nginx + 20 ms RTT") {
        summary += fmt::format("{}{} loaders, coalescing {}: {:.2f}x", summary.empty() ? "" : "; ",
                               r.loaders, r.coalesce, r.completeMs / localComplete);
      }
    fmt::print("summary: first complete frame at 20 ms RTT vs the local file (target <= 3x): {}\n",
               summary.empty() ? "not measured" : summary);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 1;
  }
}
