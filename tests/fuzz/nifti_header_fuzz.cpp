// Property: parseNiftiHeader never crashes, hangs or reads outside its input
// (ASan/UBSan); for any bytes it either throws brickstore::Error or returns a
// header a reader can trust: dims that pass validateDims, an output type that
// is defaultVoxelType(stored) or f32 when scaled (with a finite, non-zero
// slope), finite positive spacing, and a vox_offset past the header for a .nii.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>

#include <volstream/brickstore/errc.h>

#include "nifti_header.h"

namespace bs = volstream::brickstore;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::span<const std::byte> bytes(reinterpret_cast<const std::byte*>(data), size);
  std::optional<bs::detail::NiftiHeader> h;
  try {
    h = bs::detail::parseNiftiHeader(bytes, "fuzz.nii");
  } catch (const bs::Error&) {
    return 0;  // rejected: fine, as long as it was a brickstore::Error
  }
  // Checks outside the try: an Error thrown here is a violation, not a rejection.
  try {
    bs::validateDims(h->dims, "fuzz.nii");
  } catch (const bs::Error&) {
    __builtin_trap();
  }
  if (h->scale) {
    if (h->type != bs::VoxelType::kF32) __builtin_trap();
    if (!std::isfinite(h->scale->slope) || h->scale->slope == 0) __builtin_trap();
    if (!std::isfinite(h->scale->inter)) __builtin_trap();
  } else if (h->type != bs::detail::defaultVoxelType(h->stored)) {
    __builtin_trap();
  }
  for (double s : h->spacing)
    if (!std::isfinite(s) || !(s > 0)) __builtin_trap();
  if (!h->separateImageFile && h->voxOffset < bs::detail::kNiftiHeaderBytes) __builtin_trap();
  return 0;
}
