// volstream serve STORE... [--bind ADDR] [--port P] [--token T] [--config FILE]
//
// Serves each store (NAME=PATH, or PATH named by its file stem) to web viewers
// and volstream-client over HTTP + WebSocket on one port (server/PROTOCOL.md).
// The first line of stdout is the URL to open. SIGINT/SIGTERM: sessions are
// told, sockets closed, exit 0.
#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <volstream/server/server.h>

#include "cli_support.h"
#include "commands.h"

namespace volstream::app {
namespace {

struct ServeArgs {
  std::vector<std::string> stores;
  std::string bind = "127.0.0.1";
  int port = 8080;
  std::string token;
  std::string webRoot = VS_WEB_ROOT;
  std::string tf = "auto";
  double gpuBudgetMb = 256;
  double cpuCacheMb = 1024;
  double uploadBudgetMb = 64;
  int loaders = 2;
  int encoders = 2;
  int ioThreads = 2;
  int maxSessions = 64;
  int maxConnections = 256;
  int maxImageEdge = 2048;
  int framesInFlight = 2;
  double maxQueuedKb = 1024;
  double handshakeTimeout = 5;
  double idleTimeout = 300;
  std::string eglPlatform = "auto";
  bool verbose = false;
};

std::chrono::milliseconds seconds(double s) {
  return std::chrono::milliseconds(std::int64_t(s * 1000.0));
}

int runServe(const ServeArgs& args) {
  if (args.port < 0 || args.port > 65535 || !(args.gpuBudgetMb > 0) || args.cpuCacheMb < 0 ||
      !(args.uploadBudgetMb > 0) || args.loaders < 1 || args.encoders < 1 || args.ioThreads < 1 ||
      args.maxSessions < 1 || args.maxConnections < 1 || !(args.handshakeTimeout > 0) ||
      !(args.idleTimeout > 0) || !(args.maxQueuedKb >= 1))
    throw std::invalid_argument(
        "bad option: --port 0..65535, budgets > 0 (--cpu-cache >= 0), --loaders/--encoders/"
        "--io-threads/--max-sessions/--max-connections >= 1, --max-queued-kb >= 1, timeouts > 0");
  spdlog::set_level(args.verbose ? spdlog::level::info : spdlog::level::warn);
  server::ServerConfig config;
  for (const std::string& s : args.stores) config.datasets.push_back(server::parseDatasetSpec(s));
  config.bind = args.bind;
  config.port = std::uint16_t(args.port);
  config.token = args.token;
  config.webRoot = args.webRoot;
  config.defaultTf = args.tf;
  config.gpuBudgetBytes = std::uint64_t(args.gpuBudgetMb * 1048576.0);
  config.cpuCacheBytes = std::uint64_t(args.cpuCacheMb * 1048576.0);
  config.uploadBytesPerFrame = std::uint64_t(args.uploadBudgetMb * 1048576.0);
  config.loaderThreads = args.loaders;
  config.encoderThreads = args.encoders;
  config.ioThreads = args.ioThreads;
  config.maxSessions = args.maxSessions;
  config.maxHttpConnections = args.maxConnections;
  config.maxImageEdge = args.maxImageEdge;
  config.maxFramesInFlight = args.framesInFlight;
  config.maxQueuedTextBytes = std::size_t(args.maxQueuedKb * 1024.0);
  config.handshakeTimeout = seconds(args.handshakeTimeout);
  config.idleTimeout = seconds(args.idleTimeout);
  config.eglPlatform = args.eglPlatform;

  std::vector<std::string> names;
  for (const auto& d : config.datasets) names.push_back(d.name);
  server::Server server(std::move(config));
  // The URL alone on the first line: scripts and tests read it from there.
  fmt::print("{}\n", server.url());
  fmt::print("volstream serve: {} on {}:{}, Ctrl-C stops\n", fmt::join(names, ", "), args.bind,
             server.port());
  std::fflush(stdout);
  server.run();
  fmt::print("volstream serve: stopped\n");
  return 0;
}

}  // namespace

Command addServeCommand(CLI::App& app) {
  auto args = std::make_shared<ServeArgs>();
  CLI::App* cmd = app.add_subcommand(
      "serve",
      "Serve stores to web viewers and volstream-client (HTTP + WebSocket, one port); prints "
      "the URL to open");
  cmd->add_option("STORE", args->stores,
                  "Stores to serve: PATH.vbs (named by its stem) or NAME=PATH")
      ->required();
  cmd->add_option("--bind", args->bind,
                  "Address to listen on (default 127.0.0.1; any other address needs --token)");
  cmd->add_option("--port", args->port, "TCP port (default 8080; 0: any free port)");
  cmd->add_option("--token", args->token,
                  "Secret every viewer must present (hello.token; the printed URL carries it)");
  cmd->add_option("--web-root", args->webRoot, "Folder of the web viewer (default: client/web)");
  cmd->add_option("--tf", args->tf,
                  "Transfer-function preset datasets open with (default auto: by the store's "
                  "source, else grayscale)");
  cmd->add_option("--gpu-budget", args->gpuBudgetMb,
                  "GPU brick cache in MB, shared by all stores and sessions (default 256)");
  cmd->add_option("--cpu-cache", args->cpuCacheMb,
                  "CPU cache of decoded bricks in MB, split between the stores (default 1024)");
  cmd->add_option("--upload-budget", args->uploadBudgetMb,
                  "Bricks uploaded per frame, in MB (default 64)");
  cmd->add_option("--loaders", args->loaders, "Loader threads per store (default 2)");
  cmd->add_option("--encoders", args->encoders, "Frame encoder threads (default 2)");
  cmd->add_option("--io-threads", args->ioThreads, "Network threads (default 2)");
  cmd->add_option("--max-sessions", args->maxSessions, "Concurrent viewers at most (default 64)");
  cmd->add_option("--max-connections", args->maxConnections,
                  "Open HTTP connections (page, health, handshakes) at most; more are closed "
                  "at once (default 256)");
  cmd->add_option("--max-image-edge", args->maxImageEdge,
                  "Largest image width or height a viewer may ask for (default 2048, <= 4096)");
  cmd->add_option("--frames-in-flight", args->framesInFlight,
                  "Frames sent to a viewer and not yet acknowledged, at most (default 2)");
  cmd->add_option("--max-queued-kb", args->maxQueuedKb,
                  "KB of replies queued for one viewer before the server stops reading its "
                  "messages until they drain (default 1024; frames are bounded by "
                  "--frames-in-flight)");
  cmd->add_option("--handshake-timeout", args->handshakeTimeout,
                  "Seconds a new connection has to say hello (default 5)");
  cmd->add_option("--idle-timeout", args->idleTimeout,
                  "Seconds without a message before a session is closed (default 300)");
  cmd->add_option("--egl-platform", args->eglPlatform,
                  "auto | surfaceless | device (default auto)");
  cmd->add_flag("--verbose", args->verbose, "Log sessions and shutdown on stderr");
  cmd->footer(
      "Every option can also come from a TOML file: --config FILE (before or after 'serve'), "
      "its [serve] section, keys = long option names (config/volstream.toml lists them); the "
      "command line wins.");
  return {cmd, [args] { return runServe(*args); }};
}

}  // namespace volstream::app
