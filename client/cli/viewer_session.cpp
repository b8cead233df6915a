#include "viewer_session.h"

#include <variant>

#include <fmt/format.h>

#include "client_error.h"

namespace volstream::client {

using namespace volstream::protocol;

ViewerSession::ViewerSession(const ServerAddress& address, std::chrono::milliseconds timeout)
    : timeout_(timeout),
      connection_(std::make_unique<WsConnection>(address, Clock::now() + timeout)) {}

std::uint32_t ViewerSession::send(ClientBody body) {
  const std::uint32_t id = nextId_++;
  connection_->send(encode(ClientMessage{id, std::move(body)}));
  sentAt_[id] = Clock::now();
  return id;
}

Clock::time_point ViewerSession::sentAt(std::uint32_t id) const {
  auto it = sentAt_.find(id);
  return it == sentAt_.end() ? Clock::time_point{} : it->second;
}

void ViewerSession::handleServerMessage(const ServerMessage& message) {
  if (const auto* e = std::get_if<ErrorMsg>(&message.body)) {
    std::string text = e->message;
    if (message.id) text += " (message id " + std::to_string(*message.id) + ")";
    throw ServerError(e->code, text);
  }
  if (const auto* b = std::get_if<Bye>(&message.body)) {
    const std::string what = "the server ended the session: bye " + b->reason;
    if (b->reason == "shutdown") throw ConnectionLost(what);
    throw ClientError(what);
  }
}

ServerMessage ViewerSession::waitReply(std::uint32_t id, std::size_t bodyIndex, const char* what) {
  const Clock::time_point deadline = Clock::now() + timeout_;
  for (;;) {
    std::optional<Incoming> in = connection_->receive(deadline);
    if (!in) {
      throw ClientError(
          fmt::format("timed out after {:g} s waiting for {}", timeout_.count() / 1000.0, what));
    }
    if (auto* frame = std::get_if<ReceivedFrame>(&*in)) {
      ++framesReceived_;
      connection_->send(encode(ClientMessage{std::nullopt, Ack{frame->header.frameId}}));
      continue;
    }
    auto& message = std::get<ServerMessage>(*in);
    handleServerMessage(message);
    if (message.body.index() == bodyIndex && (!message.id || *message.id == id)) return message;
  }
}

Welcome ViewerSession::hello(const std::string& token) {
  Hello h;
  h.protocols = {kVersion};
  h.token = token;
  h.client = "volstream-client 0.1.0";
  const std::uint32_t id = send(h);
  ServerMessage reply = waitReply(id, ServerBody(std::in_place_type<Welcome>).index(), "welcome");
  Welcome w = std::get<Welcome>(reply.body);
  if (w.protocol != kVersion) {
    throw ClientError("the server chose protocol version " + std::to_string(w.protocol) +
                      "; this client speaks " + std::to_string(kVersion));
  }
  return w;
}

std::vector<DatasetInfo> ViewerSession::list() {
  const std::uint32_t id = send(ListDatasets{});
  ServerMessage reply =
      waitReply(id, ServerBody(std::in_place_type<Datasets>).index(), "the dataset list");
  return std::get<Datasets>(reply.body).datasets;
}

Opened ViewerSession::open(const std::string& dataset) {
  const std::uint32_t id = send(Open{dataset});
  ServerMessage reply = waitReply(id, ServerBody(std::in_place_type<Opened>).index(),
                                  ("opened for " + dataset).c_str());
  return std::get<Opened>(reply.body);
}

std::optional<ReceivedFrame> ViewerSession::nextFrame(Clock::time_point deadline) {
  for (;;) {
    std::optional<Incoming> in = connection_->receive(deadline);
    if (!in) return std::nullopt;
    if (auto* frame = std::get_if<ReceivedFrame>(&*in)) {
      ++framesReceived_;
      connection_->send(encode(ClientMessage{std::nullopt, Ack{frame->header.frameId}}));
      return std::move(*frame);
    }
    handleServerMessage(std::get<ServerMessage>(*in));
  }
}

ReceivedFrame ViewerSession::waitFinal(std::uint32_t id,
                                       const std::function<void(const ReceivedFrame&)>& onFrame) {
  const Clock::time_point deadline = Clock::now() + timeout_;
  for (;;) {
    std::optional<ReceivedFrame> frame = nextFrame(deadline);
    if (!frame) {
      throw ClientError(
          fmt::format("timed out after {:g} s waiting for the final frame of message {}",
                      timeout_.count() / 1000.0, id));
    }
    if (onFrame) onFrame(*frame);
    if (frame->header.requestId == id && frame->header.kind == FrameKind::kFinal) {
      return std::move(*frame);
    }
  }
}

void ViewerSession::close() {
  connection_->close(Clock::now() + std::chrono::seconds(2));
}

}  // namespace volstream::client
