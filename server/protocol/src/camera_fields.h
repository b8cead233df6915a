// Private: the fields of a camera (a client `camera` message and the `camera`
// of `opened`), read and written in one place.
#pragma once

#include "json_support.h"

namespace volstream::protocol::detail {

/// Reads view, eye, target, up, projection, fov_y_deg, ortho_height and
/// checks the camera is not degenerate (bad_camera). Does not check for
/// unknown fields (the caller knows whether that is an error).
CameraMsg readCamera(const ObjectReader& reader);
/// Writes the same fields, all of them.
void writeCamera(const CameraMsg& camera, OrderedJson& out);

}  // namespace volstream::protocol::detail
