// What both renderers share: the compositing mode and how a transfer function's
// default domain binds to a store.
#pragma once

#include <optional>
#include <string_view>

#include <volstream/brickstore/store.h>
#include <volstream/render/geometry.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

enum class RenderMode {
  kDvr,  ///< front-to-back emission-absorption compositing (course notes eq. 5.1)
  kMip,  ///< maximum intensity projection, classified after the maximum (ch. 1.3)
};

/// "dvr", "mip".
std::string_view toString(RenderMode mode);
/// Parses "dvr" or "mip"; nullopt otherwise.
std::optional<RenderMode> parseRenderMode(std::string_view s);

/// `tf` with its default domain bound to the store's finite value range.
TransferFunction bindToStore(const TransferFunction& tf, const brickstore::StoreHeader& header);

/// The world box [0, dims * spacing] the store's volume occupies.
Box3 worldBox(const brickstore::StoreHeader& header);

/// The reference step Δx₀ that transfer-function opacities are given for: one
/// level-0 voxel of the smallest spacing (course notes ch. 20).
double referenceStep(const brickstore::StoreHeader& header);

}  // namespace volstream::render
