// Errors of volstream-client: each becomes one "error: ..." line in main().
#pragma once

#include <stdexcept>
#include <string>

#include <volstream/protocol/messages.h>

namespace volstream::client {

/// A failure the client reports and exits on (bad URL, network, timeout,
/// malformed server message).
class ClientError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

/// The connection is gone (refused, reset, closed by the peer, or the server
/// said `bye shutdown`): orbit and list reconnect after it when --reconnect
/// allows.
class ConnectionLost : public ClientError {
 public:
  using ClientError::ClientError;
};

/// The server answered with an `error` message (printed with its code) or
/// said `bye`.
class ServerError : public ClientError {
 public:
  ServerError(protocol::Errc code, const std::string& message)
      : ClientError("server error " + std::string(protocol::toString(code)) + ": " + message),
        code_(code) {}
  protocol::Errc code() const noexcept { return code_; }

 private:
  protocol::Errc code_;
};

}  // namespace volstream::client
