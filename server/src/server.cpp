#include <volstream/server/server.h>

#include <filesystem>
#include <stdexcept>
#include <thread>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>

#include "http_session.h"
#include "server_context.h"
#include "websocket_session.h"

namespace volstream::server {

namespace net = boost::asio;
using tcp = net::ip::tcp;

DatasetSpec parseDatasetSpec(const std::string& argument) {
  DatasetSpec spec;
  // NAME=PATH, unless the '=' is inside a URL (a presigned URL's query).
  const auto eq = argument.find('=');
  const auto scheme = argument.find("://");
  if (eq != std::string::npos && (scheme == std::string::npos || eq < scheme)) {
    spec.name = argument.substr(0, eq);
    spec.path = argument.substr(eq + 1);
  } else {
    spec.path = argument;
    // The file name's stem; of a URL, its path's (without query or fragment).
    const std::string path =
        scheme == std::string::npos ? argument : argument.substr(0, argument.find_first_of("?#"));
    spec.name = std::filesystem::path(path).stem().string();
  }
  if (!protocol::isValidDatasetName(spec.name))
    throw std::invalid_argument(fmt::format(
        "{}: '{}' is not a valid dataset name (1-64 of A-Z a-z 0-9 . _ -, not starting with "
        "'.'); give one as NAME=PATH",
        argument, spec.name));
  return spec;
}

struct Server::Impl {
  net::io_context io{};
  // The acceptor, the signals and shutdown run on one strand: accept handlers
  // (any I/O thread) never race with beginShutdown closing the acceptor.
  net::strand<net::io_context::executor_type> control = net::make_strand(io);
  tcp::acceptor acceptor{control};
  net::signal_set signals{control, SIGINT, SIGTERM};
  net::steady_timer forceStop{control};
  std::uint16_t boundPort = 0;
  std::string host;
  // Refused connections not yet logged (accept handlers: on `control`).
  std::uint64_t refusedSinceLog = 0;
  std::chrono::steady_clock::time_point lastRefusalLog{};
  // Declared after io: destroyed first, so the render service and the session
  // channels it holds (their callbacks keep strands of io) go while io exists.
  std::shared_ptr<ServerContext> context = std::make_shared<ServerContext>();

  void accept() {
    acceptor.async_accept(
        net::make_strand(io), [this](boost::system::error_code ec, tcp::socket socket) {
          if (ec) {
            if (!acceptor.is_open() || context->stopping) return;
            spdlog::warn("accept: {}", ec.message());
          } else if (context->httpConnections >= context->config.maxHttpConnections) {
            // Refused before reading a byte: idle connections cannot exhaust
            // descriptors. Logged at most every 10 s, so a flood cannot fill the log.
            ++refusedSinceLog;
            const auto now = std::chrono::steady_clock::now();
            if (now - lastRefusalLog >= std::chrono::seconds(10)) {
              spdlog::warn("refused {} connection(s): {} are open (max-connections)",
                           refusedSinceLog, context->config.maxHttpConnections);
              refusedSinceLog = 0;
              lastRefusalLog = now;
            }
            boost::system::error_code ignored;
            socket.close(ignored);
          } else {
            std::make_shared<HttpSession>(std::move(socket), context)->run();
          }
          accept();
        });
  }

  // On the control strand: stop accepting, tell every session, and give them a
  // moment to close before the io_context is stopped regardless.
  void beginShutdown() {
    if (context->stopping.exchange(true)) return;
    boost::system::error_code ignored;
    acceptor.close(ignored);
    signals.cancel(ignored);
    std::vector<std::shared_ptr<WebSocketSession>> live;
    {
      std::lock_guard lock(context->sessionsMutex);
      for (auto& [id, weak] : context->sessions)
        if (auto s = weak.lock()) live.push_back(std::move(s));
    }
    for (auto& s : live) s->shutdown();
    forceStop.expires_after(std::chrono::seconds(3));
    forceStop.async_wait([this](boost::system::error_code ec) {
      if (!ec) io.stop();
    });
    // Once every session has gone, nothing is left to wait for.
    waitForSessions();
  }

  void waitForSessions() {
    bool empty;
    {
      std::lock_guard lock(context->sessionsMutex);
      empty = context->sessions.empty();
    }
    if (empty) {
      // Every session has said bye; idle keep-alive HTTP connections are
      // simply dropped.
      io.stop();
      return;
    }
    auto poll = std::make_shared<net::steady_timer>(control, std::chrono::milliseconds(20));
    poll->async_wait([this, poll](boost::system::error_code) { waitForSessions(); });
  }
};

Server::Server(ServerConfig config) : impl_(std::make_unique<Impl>()) {
  ServerContext& ctx = *impl_->context;
  if (config.datasets.empty()) throw std::runtime_error("no store to serve");
  boost::system::error_code ec;
  const auto address = net::ip::make_address(config.bind, ec);
  if (ec) throw std::runtime_error(fmt::format("--bind {}: not an IP address", config.bind));
  if (!address.is_loopback() && config.token.empty())
    throw std::runtime_error(fmt::format(
        "--bind {}: serving beyond this machine needs a token (--token T or [serve] token)",
        config.bind));
  if (config.maxImageEdge < 16 || config.maxImageEdge > 4096)
    throw std::runtime_error(
        fmt::format("max-image-edge {}: must be in 16..4096", config.maxImageEdge));
  if (config.maxFramesInFlight < 1) throw std::runtime_error("frames-in-flight must be at least 1");
  if (!std::filesystem::exists(std::filesystem::path(config.webRoot) / "index.html"))
    throw std::runtime_error(fmt::format("--web-root {}: no index.html there", config.webRoot));
  ctx.config = std::move(config);
  ctx.codecs = codec::CodecRegistry::withBuiltins();
  ctx.presets = render::TransferFunctionPresets::builtin();
  ctx.presetNames = ctx.presets.names();
  ctx.limits.maxImageEdge = ctx.config.maxImageEdge;
  ctx.catalog = std::make_unique<DatasetCatalog>(ctx.config.datasets, ctx.codecs,
                                                 ctx.config.defaultTf, ctx.presetNames);
  ctx.renderService = std::make_unique<RenderService>(ctx.config, *ctx.catalog, ctx.codecs);

  const tcp::endpoint endpoint{address, ctx.config.port};
  tcp::acceptor& acceptor = impl_->acceptor;
  acceptor.open(endpoint.protocol(), ec);
  if (!ec) acceptor.set_option(net::socket_base::reuse_address(true), ec);
  if (!ec) acceptor.bind(endpoint, ec);
  if (!ec) acceptor.listen(net::socket_base::max_listen_connections, ec);
  if (ec)
    throw std::runtime_error(
        fmt::format("cannot listen on {}:{}: {}", ctx.config.bind, ctx.config.port, ec.message()));
  impl_->boundPort = acceptor.local_endpoint().port();
  impl_->host = address.is_v6() ? fmt::format("[{}]", ctx.config.bind) : ctx.config.bind;
}

Server::~Server() {
  if (impl_->context->renderService) impl_->context->renderService->stop();
}

std::uint16_t Server::port() const {
  return impl_->boundPort;
}

std::string Server::url() const {
  const std::string& token = impl_->context->config.token;
  return fmt::format("http://{}:{}/{}", impl_->host, impl_->boundPort,
                     token.empty() ? "" : "?token=" + token);
}

void Server::run() {
  impl_->signals.async_wait([this](boost::system::error_code ec, int signal) {
    if (ec) return;
    spdlog::info("signal {}: shutting down", signal);
    impl_->beginShutdown();
  });
  impl_->accept();
  std::vector<std::thread> threads;
  for (int i = 1; i < impl_->context->config.ioThreads; ++i)
    threads.emplace_back([this] { impl_->io.run(); });
  impl_->io.run();
  for (auto& t : threads) t.join();
  impl_->context->renderService->stop();
}

void Server::stop() {
  net::post(impl_->control, [this] { impl_->beginShutdown(); });
}

}  // namespace volstream::server
