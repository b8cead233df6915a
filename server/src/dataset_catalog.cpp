#include "dataset_catalog.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

#include <fmt/format.h>

#include <volstream/render/render_settings.h>

namespace volstream::server {

using brickstore::BrickKey;

protocol::Histogram storeHistogram(const brickstore::Store& store,
                                   const codec::CodecRegistry& codecs) {
  const auto& header = store.header();
  const auto& layout = store.layout();
  int level = layout.levelCount() - 1;
  for (int L = 0; L < layout.levelCount(); ++L)
    if (layout.levelDims(L).voxelCount() <= (std::uint64_t{1} << 21)) {
      level = L;
      break;
    }
  protocol::Histogram h;
  h.level = level;
  h.range = {header.valueMin, header.valueMax};
  h.counts.assign(256, 0);
  const double lo = header.valueMin;
  const double span = header.valueMax - header.valueMin;
  auto bin = [&](double v) -> std::size_t {
    if (!std::isfinite(v)) return 256;  // NaN/Inf voxels are not counted
    if (!(span > 0)) return 0;
    const double t = (v - lo) / span * 256.0;
    return std::size_t(std::clamp(t, 0.0, 255.0));
  };
  const std::uint32_t B = layout.brickSize(), A = layout.apron(), E = layout.storedEdge();
  std::vector<std::byte> voxels(store.brickShape().byteSize());
  const auto& n = layout.bricksPerAxis(level);
  for (std::uint32_t k = 0; k < n[2]; ++k)
    for (std::uint32_t j = 0; j < n[1]; ++j)
      for (std::uint32_t i = 0; i < n[0]; ++i) {
        const BrickKey key{std::uint32_t(level), i, j, k};
        const brickstore::VoxelBox box = layout.interiorBox(key);
        const brickstore::BrickInfo* info = store.find(key);
        if (!info) continue;
        if (info->empty()) {
          const std::size_t b = bin(header.background);
          if (b < 256) h.counts[b] += box.voxelCount();
          continue;
        }
        if (store.readBrick(key, codecs, voxels)) continue;  // unreadable: left out
        codec::visitVoxelType(header.type, [&]<typename T>() {
          const T* v = reinterpret_cast<const T*>(voxels.data());
          for (std::uint64_t z = 0; z < box.hi[2] - box.lo[2]; ++z)
            for (std::uint64_t y = 0; y < box.hi[1] - box.lo[1]; ++y)
              for (std::uint64_t x = 0; x < box.hi[0] - box.lo[0]; ++x) {
                const std::size_t b = bin(double(v[((z + A) * E + (y + A)) * E + (x + A)]));
                if (b < 256) ++h.counts[b];
              }
        });
        (void)B;
      }
  return h;
}

protocol::CameraMsg toMessage(const render::Camera& camera) {
  protocol::CameraMsg m;
  m.orthographic = camera.projection == render::Projection::kOrthographic;
  m.eye = {camera.eye.x, camera.eye.y, camera.eye.z};
  m.target = {camera.target.x, camera.target.y, camera.target.z};
  m.up = {camera.up.x, camera.up.y, camera.up.z};
  m.fovYDeg = camera.fovYDegrees;
  m.orthoHeight = camera.orthoHeight;
  return m;
}

render::Camera fromMessage(const protocol::CameraMsg& m) {
  render::Camera c;
  c.projection =
      m.orthographic ? render::Projection::kOrthographic : render::Projection::kPerspective;
  c.eye = {m.eye[0], m.eye[1], m.eye[2]};
  c.target = {m.target[0], m.target[1], m.target[2]};
  c.up = {m.up[0], m.up[1], m.up[2]};
  c.fovYDegrees = m.fovYDeg;
  c.orthoHeight = m.orthoHeight;
  return c;
}

namespace {

// The preset a store opens with under "auto": the phantom kinds have their own.
std::string autoPreset(const brickstore::Store& store, const std::vector<std::string>& presets) {
  const std::string& metadata = store.metadata();
  for (const char* kind : {"shepp-logan", "cloud"})
    if (metadata.find(std::string("phantom:") + kind) != std::string::npos &&
        std::find(presets.begin(), presets.end(), kind) != presets.end())
      return kind;
  return "grayscale";
}

}  // namespace

DatasetCatalog::DatasetCatalog(const std::vector<DatasetSpec>& specs,
                               const codec::CodecRegistry& codecs, const std::string& defaultTf,
                               const std::vector<std::string>& presets) {
  if (defaultTf != "auto" && std::find(presets.begin(), presets.end(), defaultTf) == presets.end())
    throw std::runtime_error(
        fmt::format("--tf: no preset '{}' (presets: {})", defaultTf, fmt::join(presets, ", ")));
  for (const DatasetSpec& spec : specs) {
    if (find(spec.name) >= 0)
      throw std::runtime_error(fmt::format("dataset name '{}' given twice", spec.name));
    Dataset d;
    d.name = spec.name;
    d.store = spec.source ? brickstore::Store::open(spec.source, codecs)
                          : brickstore::Store::open(spec.path, codecs);
    const auto& header = d.store->header();
    d.info.name = spec.name;
    d.info.dims = {header.dims.x, header.dims.y, header.dims.z};
    d.info.type = std::string(codec::toString(header.type));
    d.info.spacing = header.spacing;
    d.info.valueRange = {header.valueMin, header.valueMax};
    d.info.levels = d.store->layout().levelCount();
    d.info.brickSize = int(d.store->layout().brickSize());
    d.info.histogram = storeHistogram(*d.store, codecs);
    d.defaultCamera = render::orbitCamera(render::worldBox(header), 0, 1);
    d.defaultTf = defaultTf == "auto" ? autoPreset(*d.store, presets) : defaultTf;
    datasets_.push_back(std::move(d));
  }
}

int DatasetCatalog::find(const std::string& name) const {
  for (std::size_t i = 0; i < datasets_.size(); ++i)
    if (datasets_[i].name == name) return int(i);
  return -1;
}

}  // namespace volstream::server
