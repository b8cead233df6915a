// The streaming render server: HTTP for the web viewer and one WebSocket per
// viewer on one port (Boost.Asio + Beast), one render thread that owns the EGL
// context and the GPU brick cache shared by every session, and a small pool
// that encodes frames (JPEG, PNG) off the render thread. The wire protocol is
// server/PROTOCOL.md.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace volstream::brickstore {
class ByteSource;
}

namespace volstream::server {

/// One store served under a name.
struct DatasetSpec {
  std::string name;  ///< protocol::isValidDatasetName
  std::string path;  ///< the .vbs file, or an http(s):// URL of one
  /// When set, the store is read from this source instead of opening `path`
  /// (<volstream/brickstore/byte_source.h>: the file-access seam tests use to
  /// inject faults; other byte sources plug in here).
  std::shared_ptr<const brickstore::ByteSource> source;
};

/// Parses a serve argument: "name=path" or "path" (name = the file stem).
/// Throws std::invalid_argument naming the argument when the name is not a
/// valid dataset name.
DatasetSpec parseDatasetSpec(const std::string& argument);

struct ServerConfig {
  std::vector<DatasetSpec> datasets;
  std::string bind = "127.0.0.1";
  std::uint16_t port = 8080;  ///< 0: any free port (Server::port() tells which)
  /// Required in hello when non-empty; binding a non-loopback address without
  /// one is refused.
  std::string token;
  std::string webRoot;  ///< folder of the web viewer (index.html, ...)
  /// Default transfer-function preset of opened datasets; "auto": by the
  /// store's source (phantom kinds have their own preset), else "grayscale".
  std::string defaultTf = "auto";

  int ioThreads = 2;
  int encoderThreads = 2;
  int maxSessions = 64;
  /// Open connections not upgraded to a WebSocket (page and health requests,
  /// handshakes in progress); more are closed at accept.
  int maxHttpConnections = 256;
  int maxImageEdge = 2048;
  int maxFramesInFlight = 2;
  std::chrono::milliseconds handshakeTimeout{5000};
  std::chrono::milliseconds idleTimeout{300000};
  /// Bytes of text replies queued for one session before the server stops
  /// reading its messages until they drain.
  std::size_t maxQueuedTextBytes = std::size_t{1} << 20;

  // The GPU cache (render::GpuCacheOptions).
  std::uint64_t gpuBudgetBytes = std::uint64_t{256} << 20;
  std::uint64_t cpuCacheBytes = std::uint64_t{1024} << 20;
  std::uint64_t uploadBytesPerFrame = std::uint64_t{64} << 20;
  int loaderThreads = 2;
  std::string eglPlatform = "auto";
};

/// A running server. The constructor opens every store, binds the port and
/// starts the render thread; run() serves until stop() (or a signal handled by
/// the caller) and returns after every session was told and closed and every
/// thread joined.
class Server {
 public:
  /// Throws std::runtime_error with one line: a store that cannot be opened,
  /// a duplicate dataset name, an address that cannot be bound, a
  /// non-loopback bind without a token, no GL context.
  explicit Server(ServerConfig config);
  ~Server();
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// The bound port (the chosen one with port 0).
  std::uint16_t port() const;
  /// "http://127.0.0.1:PORT/" (with "?token=..." when a token is set).
  std::string url() const;
  /// Serves on the calling thread plus ioThreads - 1 more; returns after stop().
  /// SIGINT and SIGTERM stop it.
  void run();
  /// Thread-safe: stop accepting, send "bye shutdown" to every session, close
  /// their sockets, stop the render thread.
  void stop();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace volstream::server
