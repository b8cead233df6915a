// What every connection of a server shares: the configuration, the datasets,
// the transfer-function presets, the render service and the live sessions.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <unordered_map>

#include <volstream/codec/codec.h>
#include <volstream/render/transfer_function.h>
#include <volstream/server/server.h>

#include "dataset_catalog.h"
#include "render_service.h"

namespace volstream::server {

class WebSocketSession;

struct ServerContext {
  ServerConfig config;
  codec::CodecRegistry codecs;
  render::TransferFunctionPresets presets;
  std::vector<std::string> presetNames;
  std::unique_ptr<DatasetCatalog> catalog;
  std::unique_ptr<RenderService> renderService;
  protocol::Limits limits;  ///< the parser's, maxImageEdge from the config

  std::atomic<bool> stopping{false};
  std::atomic<std::uint32_t> nextSessionId{1};
  /// Connections not (yet) upgraded to a WebSocket, capped by
  /// config.maxHttpConnections (counted by HttpSession's lifetime).
  std::atomic<int> httpConnections{0};
  std::mutex sessionsMutex;
  std::unordered_map<std::uint32_t, std::weak_ptr<WebSocketSession>> sessions;
};

}  // namespace volstream::server
