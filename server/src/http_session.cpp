#include "http_session.h"

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <fmt/format.h>
#include <boost/asio/dispatch.hpp>
#include <boost/beast/websocket.hpp>

#include "websocket_session.h"

namespace volstream::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

constexpr std::size_t kMaxHeaderBytes = 8 * 1024;
constexpr std::size_t kMaxFileBytes = 16 * 1024 * 1024;
constexpr auto kHttpIdle = std::chrono::seconds(30);

// PROTOCOL.md "Transport": flat names only, never a path.
bool isServableName(std::string_view name) {
  if (name.empty() || name.size() > 64 || name.front() == '.') return false;
  for (char c : name)
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '.' || c == '_' || c == '-'))
      return false;
  return true;
}

std::string_view contentType(std::string_view name) {
  const auto ends = [&](std::string_view ext) { return name.ends_with(ext); };
  if (ends(".html")) return "text/html; charset=utf-8";
  if (ends(".js") || ends(".mjs")) return "text/javascript; charset=utf-8";
  if (ends(".css")) return "text/css; charset=utf-8";
  if (ends(".svg")) return "image/svg+xml";
  if (ends(".png")) return "image/png";
  if (ends(".json")) return "application/json";
  if (ends(".ico")) return "image/x-icon";
  return "";
}

http::response<http::string_body> textResponse(const http::request<http::empty_body>& request,
                                               http::status status, std::string body,
                                               std::string_view type = "text/plain") {
  http::response<http::string_body> r{status, request.version()};
  r.set(http::field::server, "volstream " VS_VERSION);
  r.set(http::field::content_type, beast::string_view(type.data(), type.size()));
  r.set(http::field::cache_control, "no-cache");
  r.keep_alive(request.keep_alive());
  r.body() = std::move(body);
  r.prepare_payload();
  return r;
}

}  // namespace

http::response<http::string_body> handleHttpRequest(const http::request<http::empty_body>& request,
                                                    const ServerContext& context) {
  if (request.method() != http::verb::get && request.method() != http::verb::head)
    return textResponse(request, http::status::method_not_allowed,
                        "volstream: only GET and HEAD are served\n");
  const auto rawTarget = request.target();
  std::string_view target(rawTarget.data(), rawTarget.size());
  if (const auto q = target.find('?'); q != std::string_view::npos) target = target.substr(0, q);
  if (target == "/api/health")
    return textResponse(
        request, http::status::ok,
        fmt::format(R"({{"status": "ok", "server": "volstream {}", "protocol": [{}]}})", VS_VERSION,
                    protocol::kVersion) +
            "\n",
        "application/json");
  if (!target.starts_with('/'))
    return textResponse(request, http::status::bad_request, "volstream: bad request target\n");
  std::string_view name = target.substr(1);
  if (name.empty()) name = "index.html";
  const std::string_view type = contentType(name);
  if (!isServableName(name) || type.empty())
    return textResponse(request, http::status::not_found,
                        fmt::format("volstream: no such file: {}\n", target));
  const std::filesystem::path path = std::filesystem::path(context.config.webRoot) / name;
  std::ifstream in(path, std::ios::binary);
  std::error_code ec;
  const auto size = std::filesystem::file_size(path, ec);
  if (!in || ec || size > kMaxFileBytes)
    return textResponse(request, http::status::not_found,
                        fmt::format("volstream: no such file: {}\n", target));
  std::string body(std::size_t(size), '\0');
  in.read(body.data(), std::streamsize(size));
  auto r = textResponse(request, http::status::ok, std::move(body), type);
  if (request.method() == http::verb::head) r.body().clear();
  return r;
}

HttpSession::HttpSession(tcp::socket&& socket, std::shared_ptr<ServerContext> context)
    : stream_(std::move(socket)), context_(std::move(context)) {
  ++context_->httpConnections;
}

HttpSession::~HttpSession() {
  --context_->httpConnections;
}

void HttpSession::run() {
  net::dispatch(stream_.get_executor(), [self = shared_from_this()] { self->read(); });
}

void HttpSession::read() {
  parser_.emplace();
  parser_->header_limit(kMaxHeaderBytes);
  parser_->body_limit(0);
  stream_.expires_after(kHttpIdle);
  http::async_read(
      stream_, buffer_, *parser_,
      [self = shared_from_this()](beast::error_code ec, std::size_t) { self->onRead(ec); });
}

void HttpSession::onRead(beast::error_code ec) {
  if (ec == http::error::header_limit || ec == http::error::body_limit ||
      ec == http::error::unexpected_body) {
    http::request<http::empty_body> dummy;
    auto r = textResponse(dummy, http::status::payload_too_large,
                          "volstream: request over the 8 KiB head limit or with a body\n");
    r.keep_alive(false);
    write(std::move(r));
    return;
  }
  if (ec) return close();
  const auto& request = parser_->get();
  if (boost::beast::websocket::is_upgrade(request)) {
    const auto rawTarget = request.target();
    std::string_view target(rawTarget.data(), rawTarget.size());
    if (const auto q = target.find('?'); q != std::string_view::npos) target = target.substr(0, q);
    if (target == "/ws") {
      stream_.expires_never();  // the WebSocket session sets its own timeouts
      std::make_shared<WebSocketSession>(stream_.release_socket(), context_)
          ->run(parser_->release());
      return;
    }
  }
  write(handleHttpRequest(request, *context_));
}

void HttpSession::write(http::response<http::string_body> response) {
  auto shared = std::make_shared<http::response<http::string_body>>(std::move(response));
  http::async_write(stream_, *shared,
                    [self = shared_from_this(), shared](beast::error_code ec, std::size_t) {
                      if (ec || !shared->keep_alive()) return self->close();
                      self->read();
                    });
}

void HttpSession::close() {
  beast::error_code ec;
  stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
}

}  // namespace volstream::server
