#include "websocket_session.h"

#include <algorithm>
#include <cstring>

#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <boost/asio/post.hpp>

#include <volstream/render/errc.h>

namespace volstream::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using protocol::Errc;
using protocol::ProtocolError;
using protocol::ViewKind;

namespace {

template <class... Ts>
struct Overloaded : Ts... {
  using Ts::operator()...;
};
template <class... Ts>
Overloaded(Ts...) -> Overloaded<Ts...>;

// Token comparison that takes the same time wherever the first difference is.
bool sameToken(std::string_view a, std::string_view b) {
  unsigned diff = a.size() == b.size() ? 0u : 1u;
  for (std::size_t i = 0; i < std::max(a.size(), b.size()); ++i)
    diff |= unsigned(i < a.size() ? a[i] : 0) ^ unsigned(i < b.size() ? b[i] : 0);
  return diff == 0;
}

}  // namespace

WebSocketSession::WebSocketSession(tcp::socket&& socket, std::shared_ptr<ServerContext> context)
    : ws_(std::move(socket)),
      context_(std::move(context)),
      channel_(std::make_shared<SessionChannel>(context_->nextSessionId++)),
      handshakeTimer_(ws_.get_executor()),
      idleTimer_(ws_.get_executor()) {}

WebSocketSession::~WebSocketSession() {
  std::lock_guard lock(channel_->mutex);
  channel_->closed = true;
}

void WebSocketSession::run(http::request<http::empty_body> request) {
  // Transport timeouts: a ping after 20 s of silence, dropped after 40 s
  // without an answer (PROTOCOL.md "Session").
  websocket::stream_base::timeout timeout{};
  timeout.handshake_timeout = context_->config.handshakeTimeout;
  timeout.idle_timeout = std::chrono::seconds(40);
  timeout.keep_alive_pings = true;
  ws_.set_option(timeout);
  ws_.set_option(websocket::stream_base::decorator(
      [](websocket::response_type& r) { r.set(http::field::server, "volstream " VS_VERSION); }));
  ws_.read_message_max(std::size_t{1} << 20);
  ws_.auto_fragment(false);
  ws_.async_accept(request,
                   [self = shared_from_this()](beast::error_code ec) { self->onAccept(ec); });
}

void WebSocketSession::onAccept(beast::error_code ec) {
  if (ec) return end();
  {
    std::lock_guard lock(context_->sessionsMutex);
    if (context_->stopping) {
      closeWith("shutdown", websocket::close_code::going_away);
      return;
    }
    if (int(context_->sessions.size()) >= context_->config.maxSessions) {
      sendError(Errc::kNotReady, fmt::format("the server has its maximum of {} sessions",
                                             context_->config.maxSessions));
      closeWith("too_many_sessions", websocket::close_code::policy_error);
      return;
    }
    context_->sessions[channel_->id] = weak_from_this();
    registered_ = true;
  }
  std::weak_ptr<WebSocketSession> weak = weak_from_this();
  auto executor = ws_.get_executor();
  channel_->deliverFrame = [weak, executor](OutgoingFrame frame) {
    net::post(executor, [weak, frame = std::move(frame)]() mutable {
      if (auto self = weak.lock()) self->queueFrame(std::move(frame));
    });
  };
  channel_->deliverError = [weak, executor](Errc code, std::string message) {
    net::post(executor, [weak, code, message = std::move(message)] {
      if (auto self = weak.lock()) self->sendError(code, message);
    });
  };
  handshakeTimer_.expires_after(context_->config.handshakeTimeout);
  handshakeTimer_.async_wait([weak](beast::error_code timerEc) {
    auto self = weak.lock();
    if (timerEc || !self || self->state_ != State::kConnected) return;
    self->closeWith("handshake_timeout", websocket::close_code::policy_error);
  });
  armIdleTimer();
  read();
}

void WebSocketSession::armIdleTimer() {
  idleTimer_.expires_after(context_->config.idleTimeout);
  idleTimer_.async_wait([weak = weak_from_this()](beast::error_code ec) {
    auto self = weak.lock();
    if (ec || !self) return;
    self->closeWith("idle", websocket::close_code::normal);
  });
}

void WebSocketSession::read() {
  if (ended_ || reading_ || closeAfterWrites_) return;
  reading_ = true;
  ws_.async_read(buffer_, [self = shared_from_this()](beast::error_code ec, std::size_t) {
    self->reading_ = false;
    self->onRead(ec);
  });
}

void WebSocketSession::onRead(beast::error_code ec) {
  if (ec) return end();  // closed by the peer, timed out, over 1 MiB (Beast closes with 1009)
  if (!ws_.got_text()) {
    sendError(Errc::kNotText, "binary messages are not accepted from clients; send JSON text");
  } else {
    const std::string text = beast::buffers_to_string(buffer_.data());
    handle(text);
  }
  buffer_.consume(buffer_.size());
  // Back-pressure: a client that sends faster than it reads our replies waits.
  if (queuedTextBytes_ <= context_->config.maxQueuedTextBytes) read();
}

void WebSocketSession::handle(std::string_view text) {
  protocol::ClientMessage message;
  try {
    message = protocol::parseClientMessage(text, context_->limits);
  } catch (const ProtocolError& e) {
    sendError(e.code(), e.what(), e.id());
    return;
  }
  armIdleTimer();
  try {
    dispatch(message);
  } catch (const ProtocolError& e) {
    sendError(e.code(), e.what(), message.id);
  } catch (const std::exception& e) {
    sendError(Errc::kInternal, e.what(), message.id);
  }
}

std::shared_ptr<const render::TransferFunction> WebSocketSession::resolveTf(
    const protocol::TfMsg& tf) const {
  if (!tf.preset.empty()) {
    const render::TransferFunction* preset = context_->presets.find(tf.preset);
    if (!preset)
      throw ProtocolError(Errc::kUnknownPreset,
                          fmt::format("no transfer-function preset '{}' (presets: {})", tf.preset,
                                      fmt::join(context_->presetNames, ", ")));
    return std::make_shared<const render::TransferFunction>(*preset);
  }
  std::vector<render::TfPoint> points;
  points.reserve(tf.points.size());
  for (const auto& p : tf.points) points.push_back({p.x, p.rgba});
  std::optional<std::pair<double, double>> domain;
  if (tf.domain) domain = std::pair{(*tf.domain)[0], (*tf.domain)[1]};
  try {
    return std::make_shared<const render::TransferFunction>(
        render::TransferFunction::fromPoints(std::move(points), tf.resolution, domain));
  } catch (const render::Error& e) {
    throw ProtocolError(Errc::kBadTf, e.what());
  }
}

void WebSocketSession::dispatch(const protocol::ClientMessage& message) {
  const auto now = Clock::now();
  const std::uint32_t requestId = message.id.value_or(0);
  const auto requireViewing = [&](std::string_view what) {
    if (state_ == State::kConnected)
      throw ProtocolError(Errc::kNotReady, fmt::format("'{}' before 'hello'", what));
    if (state_ != State::kViewing)
      throw ProtocolError(Errc::kNotReady, fmt::format("'{}' before 'open'", what));
  };
  const auto requireReady = [&](std::string_view what) {
    if (state_ == State::kConnected)
      throw ProtocolError(Errc::kNotReady, fmt::format("'{}' before 'hello'", what));
  };
  bool wake = false;
  std::visit(Overloaded{
                 [&](const protocol::Hello& hello) {
                   if (state_ != State::kConnected)
                     throw ProtocolError(Errc::kBadState, "'hello' was already received");
                   if (std::find(hello.protocols.begin(), hello.protocols.end(),
                                 protocol::kVersion) == hello.protocols.end()) {
                     sendError(Errc::kUnsupportedVersion,
                               fmt::format("this server speaks protocol version {} only",
                                           protocol::kVersion),
                               message.id);
                     closeWith("unsupported_version", websocket::close_code::policy_error);
                     return;
                   }
                   if (!context_->config.token.empty() &&
                       !sameToken(hello.token, context_->config.token)) {
                     sendError(Errc::kUnauthorized,
                               hello.token.empty() ? "this server needs a token (hello.token)"
                                                   : "wrong token",
                               message.id);
                     closeWith("unauthorized", websocket::close_code::policy_error);
                     return;
                   }
                   state_ = State::kReady;
                   handshakeTimer_.cancel();
                   protocol::Welcome w;
                   w.server = "volstream " VS_VERSION;
                   w.session = channel_->id;
                   w.limits.maxMessageBytes = context_->limits.maxMessageBytes;
                   w.limits.maxImageEdge = context_->limits.maxImageEdge;
                   w.limits.maxTfPoints = context_->limits.maxTfPoints;
                   w.limits.maxFramesInFlight = context_->config.maxFramesInFlight;
                   context_->renderService->attach(channel_);
                   reply(message, w);
                 },
                 [&](const protocol::ListDatasets&) {
                   requireReady("list");
                   protocol::Datasets d;
                   for (const Dataset& ds : context_->catalog->datasets())
                     d.datasets.push_back(ds.info);
                   reply(message, d);
                 },
                 [&](const protocol::Open& open) {
                   requireReady("open");
                   const int index = context_->catalog->find(open.dataset);
                   if (index < 0) {
                     std::vector<std::string> names;
                     for (const Dataset& ds : context_->catalog->datasets())
                       names.push_back(ds.name);
                     throw ProtocolError(Errc::kUnknownDataset,
                                         fmt::format("no dataset '{}' (datasets: {})", open.dataset,
                                                     fmt::join(names, ", ")));
                   }
                   const Dataset& ds = context_->catalog->datasets()[std::size_t(index)];
                   protocol::TfMsg preset;
                   preset.preset = ds.defaultTf;
                   auto tf = resolveTf(preset);
                   {
                     std::lock_guard lock(channel_->mutex);
                     channel_->dataset = index;
                     ++channel_->datasetGeneration;
                     channel_->tf = std::move(tf);
                     channel_->mode = render::RenderMode::kDvr;
                     channel_->iso = std::numeric_limits<double>::quiet_NaN();
                     channel_->shading = false;
                     channel_->quality = Quality{};
                     for (int v = 0; v < protocol::kViewCount; ++v) {
                       ViewRequest& view = channel_->views[std::size_t(v)];
                       const bool is3d = v == int(ViewKind::k3d);
                       view.enabled = is3d;
                       view.camera = ds.defaultCamera;
                       view.width = view.height = is3d ? 512 : 256;
                       view.slicePosition = 0.5;
                     }
                     channel_->touchAllLocked(requestId, now);
                   }
                   state_ = State::kViewing;
                   protocol::Opened o;
                   o.dataset = ds.info;
                   o.camera = toMessage(ds.defaultCamera);
                   o.tf = ds.defaultTf;
                   o.presets = context_->presetNames;
                   reply(message, o);
                   wake = true;
                 },
                 [&](const protocol::CloseDataset&) {
                   requireViewing("close");
                   {
                     std::lock_guard lock(channel_->mutex);
                     channel_->dataset = -1;
                     ++channel_->datasetGeneration;
                   }
                   state_ = State::kReady;
                   reply(message, protocol::Closed{});
                   wake = true;
                 },
                 [&](const protocol::CameraMsg& m) {
                   requireViewing("camera");
                   const render::Camera camera = fromMessage(m);
                   try {
                     render::CameraFrame check(camera, 64, 64);
                   } catch (const render::Error& e) {
                     throw ProtocolError(Errc::kBadCamera, e.what());
                   }
                   std::lock_guard lock(channel_->mutex);
                   ViewRequest& view = channel_->views[std::size_t(ViewKind::k3d)];
                   view.camera = camera;
                   view.touch(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::TfMsg& m) {
                   requireViewing("tf");
                   auto tf = resolveTf(m);
                   std::lock_guard lock(channel_->mutex);
                   channel_->tf = std::move(tf);
                   channel_->touchAllLocked(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::ModeMsg& m) {
                   requireViewing("mode");
                   std::lock_guard lock(channel_->mutex);
                   channel_->mode = m.mode == protocol::Mode::kMip   ? render::RenderMode::kMip
                                    : m.mode == protocol::Mode::kIso ? render::RenderMode::kIso
                                                                     : render::RenderMode::kDvr;
                   channel_->iso = m.iso.value_or(std::numeric_limits<double>::quiet_NaN());
                   if (m.shading) channel_->shading = *m.shading;
                   channel_->touchAllLocked(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::QualityMsg& m) {
                   requireViewing("quality");
                   std::lock_guard lock(channel_->mutex);
                   Quality& q = channel_->quality;
                   if (m.lodTolerance) q.lodTolerance = *m.lodTolerance;
                   if (m.step) q.step = *m.step;
                   if (m.ert) q.ert = *m.ert;
                   if (m.jpegQuality) q.jpegQuality = *m.jpegQuality;
                   if (m.interactionQuality) q.interactionQuality = *m.interactionQuality;
                   if (m.interactionScale) q.interactionScale = *m.interactionScale;
                   if (m.interactionLod) q.interactionLod = *m.interactionLod;
                   if (m.stillMs) q.stillMs = *m.stillMs;
                   if (m.lossless) q.lossless = *m.lossless;
                   if (m.interactionBudgetMs) q.interactionBudgetMs = *m.interactionBudgetMs;
                   if (m.accumulate) q.accumulate = *m.accumulate;
                   if (m.preintegration) q.preintegration = *m.preintegration;
                   channel_->touchAllLocked(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::ResizeMsg& m) {
                   requireViewing("resize");
                   std::lock_guard lock(channel_->mutex);
                   ViewRequest& view = channel_->views[std::size_t(m.view)];
                   view.width = m.width;
                   view.height = m.height;
                   view.touch(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::SliceMsg& m) {
                   requireViewing("slice");
                   std::lock_guard lock(channel_->mutex);
                   ViewRequest& view = channel_->views[std::size_t(m.view)];
                   view.enabled = m.enabled;
                   view.slicePosition = m.position;
                   view.touch(requestId, now);
                   wake = true;
                 },
                 [&](const protocol::Ack& ack) {
                   requireViewing("ack");
                   const std::uint32_t upTo = std::min(ack.frame, lastSentFrame_);
                   if (upTo > lastAckedFrame_) {
                     releaseCredits(int(upTo - lastAckedFrame_));
                     lastAckedFrame_ = upTo;
                   }
                 },
                 [&](const protocol::StatsRequest&) {
                   requireReady("stats");
                   const RenderCounters c = context_->renderService->counters();
                   protocol::StatsReply s;
                   s.framesSent = framesSent_;
                   s.bytesSent = bytesSent_;
                   s.framesDropped = framesDropped_;
                   {
                     std::lock_guard lock(channel_->mutex);
                     s.framesInFlight = channel_->framesInFlight;
                   }
                   {
                     std::lock_guard lock(context_->sessionsMutex);
                     s.sessions = context_->sessions.size();
                   }
                   s.framesRendered = c.framesRendered;
                   s.renderQueue = c.renderQueue;
                   s.slots = c.slots;
                   s.resident = c.resident;
                   s.hits = c.hits;
                   s.misses = c.misses;
                   s.uploads = c.uploads;
                   s.evictions = c.evictions;
                   s.atlasBytes = c.atlasBytes;
                   s.cpuHits = c.cpuHits;
                   s.cpuMisses = c.cpuMisses;
                   s.cpuResidentBytes = c.cpuResidentBytes;
                   reply(message, s);
                 },
             },
             message.body);
  if (wake) context_->renderService->wake();
}

void WebSocketSession::releaseCredits(int frames) {
  if (frames <= 0) return;
  {
    std::lock_guard lock(channel_->mutex);
    channel_->framesInFlight = std::max(0, channel_->framesInFlight - frames);
  }
  context_->renderService->wake();
}

void WebSocketSession::reply(const protocol::ClientMessage& request, protocol::ServerBody body) {
  sendText(protocol::encode(protocol::ServerMessage{request.id, std::move(body)}));
}

void WebSocketSession::sendError(Errc code, const std::string& message,
                                 std::optional<std::uint32_t> id) {
  sendText(protocol::encode(protocol::ServerMessage{id, protocol::ErrorMsg{code, message}}));
}

void WebSocketSession::sendText(std::string text) {
  if (ended_ || closeAfterWrites_) return;
  queuedTextBytes_ += text.size();
  Outgoing o;
  o.text = std::move(text);
  queue_.push_back(std::move(o));
  write();
}

void WebSocketSession::closeWith(std::string reason, websocket::close_code code) {
  if (ended_ || closeAfterWrites_) return;
  sendText(protocol::encode(protocol::ServerMessage{{}, protocol::Bye{std::move(reason)}}));
  closeAfterWrites_ = code;
  handshakeTimer_.cancel();
  idleTimer_.cancel();
  write();
}

void WebSocketSession::queueFrame(OutgoingFrame frame) {
  const std::size_t view = std::size_t(frame.view);
  // Encoders may finish out of order: a frame older than one already queued
  // or sent for its view is dropped, as is a queued frame a newer one replaces.
  if (ended_ || closeAfterWrites_ || frame.sequence <= lastSequence_[view]) {
    ++framesDropped_;
    releaseCredits(1);
    return;
  }
  lastSequence_[view] = frame.sequence;
  const std::size_t first = writing_ ? 1 : 0;  // the front is being written
  for (std::size_t i = first; i < queue_.size(); ++i)
    if (queue_[i].binary && queue_[i].view == frame.view) {
      queue_[i].frame = std::move(frame.bytes);
      ++framesDropped_;
      releaseCredits(1);
      return;
    }
  Outgoing o;
  o.binary = true;
  o.frame = std::move(frame.bytes);
  o.view = frame.view;
  queue_.push_back(std::move(o));
  write();
}

void WebSocketSession::write() {
  if (writing_ || ended_) return;
  if (queue_.empty()) {
    if (closeAfterWrites_) {
      writing_ = true;
      ws_.async_close(*closeAfterWrites_, [self = shared_from_this()](beast::error_code) {
        self->writing_ = false;
        self->end();
      });
    }
    return;
  }
  writing_ = true;
  Outgoing& o = queue_.front();
  ws_.text(!o.binary);
  if (o.binary) {
    // Frames are numbered in the order they go out (PROTOCOL.md frame_id).
    const std::uint32_t id = ++lastSentFrame_;
    const std::uint8_t le[4] = {std::uint8_t(id), std::uint8_t(id >> 8), std::uint8_t(id >> 16),
                                std::uint8_t(id >> 24)};
    std::memcpy(o.frame.data() + 8, le, 4);
    ws_.async_write(
        net::buffer(o.frame),
        [self = shared_from_this()](beast::error_code ec, std::size_t) { self->onWrite(ec); });
  } else {
    ws_.async_write(
        net::buffer(o.text),
        [self = shared_from_this()](beast::error_code ec, std::size_t) { self->onWrite(ec); });
  }
}

void WebSocketSession::onWrite(beast::error_code ec) {
  writing_ = false;
  if (ec) return end();  // the client vanished (mid-frame or not): this session ends
  Outgoing& o = queue_.front();
  if (o.binary) {
    ++framesSent_;
    bytesSent_ += o.frame.size();
  } else {
    queuedTextBytes_ -= o.text.size();
  }
  queue_.pop_front();
  write();
  if (!reading_ && queuedTextBytes_ <= context_->config.maxQueuedTextBytes / 2) read();
}

void WebSocketSession::end() {
  if (ended_) return;
  ended_ = true;
  handshakeTimer_.cancel();
  idleTimer_.cancel();
  {
    std::lock_guard lock(channel_->mutex);
    channel_->closed = true;
  }
  if (registered_) {
    std::lock_guard lock(context_->sessionsMutex);
    context_->sessions.erase(channel_->id);
  }
  context_->renderService->wake();
  beast::error_code ignored;
  beast::get_lowest_layer(ws_).socket().close(ignored);
}

void WebSocketSession::shutdown() {
  net::post(ws_.get_executor(), [self = shared_from_this()] {
    self->closeWith("shutdown", websocket::close_code::going_away);
  });
}

}  // namespace volstream::server
