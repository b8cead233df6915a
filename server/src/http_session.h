// One HTTP/1.1 connection: the web viewer's static files, /api/health, and the
// upgrade of GET /ws to a WebSocket session (PROTOCOL.md "Transport").
#pragma once

#include <memory>
#include <optional>

#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>

#include "server_context.h"

namespace volstream::server {

class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(boost::asio::ip::tcp::socket&& socket, std::shared_ptr<ServerContext> context);
  ~HttpSession();
  HttpSession(const HttpSession&) = delete;
  HttpSession& operator=(const HttpSession&) = delete;
  void run();

 private:
  void read();
  void onRead(boost::beast::error_code ec);
  void write(boost::beast::http::response<boost::beast::http::string_body> response);
  void close();

  boost::beast::tcp_stream stream_;
  boost::beast::flat_buffer buffer_;
  std::shared_ptr<ServerContext> context_;
  std::optional<boost::beast::http::request_parser<boost::beast::http::empty_body>> parser_;
};

/// The response to a plain (non-upgrade) request. Exposed for tests.
boost::beast::http::response<boost::beast::http::string_body> handleHttpRequest(
    const boost::beast::http::request<boost::beast::http::empty_body>& request,
    const ServerContext& context);

}  // namespace volstream::server
