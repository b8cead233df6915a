// The address volstream-client connects to, from the URL the server prints.
#pragma once

#include <string>
#include <string_view>

namespace volstream::client {

struct ServerAddress {
  std::string host;    ///< without brackets for IPv6
  std::string port;    ///< "80" when the URL has none
  std::string target;  ///< the WebSocket path: "/ws"
  std::string token;   ///< from "?token=", percent-decoded; empty: none
  std::string toString() const;
};

/// Accepts `http://HOST[:PORT][/PATH][?token=T]` (the page URL the server
/// prints; the session is at /ws) and `ws://HOST[:PORT]/PATH[?token=T]`.
/// Throws ClientError naming what is wrong.
ServerAddress parseServerUrl(std::string_view url);

}  // namespace volstream::client
