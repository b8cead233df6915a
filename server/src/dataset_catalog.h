// The stores a server serves, opened once at start: each one's protocol
// description (dims, type, value range, a histogram for the transfer-function
// editor), its default camera and transfer function.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <volstream/brickstore/store.h>
#include <volstream/codec/codec.h>
#include <volstream/protocol/messages.h>
#include <volstream/render/camera.h>
#include <volstream/server/server.h>

namespace volstream::server {

struct Dataset {
  std::string name;
  std::shared_ptr<const brickstore::Store> store;
  protocol::DatasetInfo info;
  render::Camera defaultCamera;
  std::string defaultTf;  ///< a preset name
};

/// Immutable after construction; shared by every thread.
class DatasetCatalog {
 public:
  /// Opens every store and computes its histogram. `defaultTf` as
  /// ServerConfig::defaultTf. Throws std::runtime_error naming the file, or a
  /// duplicate name.
  DatasetCatalog(const std::vector<DatasetSpec>& specs, const codec::CodecRegistry& codecs,
                 const std::string& defaultTf, const std::vector<std::string>& presets);

  const std::vector<Dataset>& datasets() const { return datasets_; }
  /// Index of `name`, or -1.
  int find(const std::string& name) const;

 private:
  std::vector<Dataset> datasets_;
};

/// The 256-bin histogram of the finest level with at most 2^21 voxels
/// (interior voxels of its stored bricks; empty bricks count as background),
/// over the store's value range (PROTOCOL.md "dataset").
protocol::Histogram storeHistogram(const brickstore::Store& store,
                                   const codec::CodecRegistry& codecs);

/// render::Camera <-> the protocol's camera fields.
protocol::CameraMsg toMessage(const render::Camera& camera);
render::Camera fromMessage(const protocol::CameraMsg& camera);

}  // namespace volstream::server
