#include <volstream/render/render_settings.h>

#include <algorithm>

namespace volstream::render {

std::string_view toString(RenderMode mode) {
  return mode == RenderMode::kMip ? "mip" : "dvr";
}

std::optional<RenderMode> parseRenderMode(std::string_view s) {
  if (s == "dvr") return RenderMode::kDvr;
  if (s == "mip") return RenderMode::kMip;
  return std::nullopt;
}

TransferFunction bindToStore(const TransferFunction& tf, const brickstore::StoreHeader& header) {
  return tf.withDomain({header.valueMin, header.valueMax});
}

Box3 worldBox(const brickstore::StoreHeader& h) {
  return {{0, 0, 0},
          {double(h.dims.x) * h.spacing[0], double(h.dims.y) * h.spacing[1],
           double(h.dims.z) * h.spacing[2]}};
}

double referenceStep(const brickstore::StoreHeader& h) {
  return std::min({h.spacing[0], h.spacing[1], h.spacing[2]});
}

}  // namespace volstream::render
