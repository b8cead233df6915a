// Property: parseSidecarHeader never crashes, hangs or reads outside its input
// (ASan/UBSan); for any text it either throws brickstore::Error or returns a
// header a reader can trust: dims that pass validateDims, finite positive
// spacing, a non-empty data file name, and "voxels end the file" (headerBytes
// unset) only with raw encoding. Input starting with "NRRD" is parsed as a .nhdr,
// anything else as a .mhd, so seeds are plain header files.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string_view>

#include <volstream/brickstore/errc.h>

#include "sidecar_header.h"

namespace bs = volstream::brickstore;

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const auto kind = text.starts_with("NRRD") ? bs::detail::SidecarKind::kNrrd
                                             : bs::detail::SidecarKind::kMetaImage;
  std::optional<bs::detail::SidecarHeader> h;
  try {
    h = bs::detail::parseSidecarHeader(text, "fuzz.hdr", kind);
  } catch (const bs::Error&) {
    return 0;  // rejected: fine, as long as it was a brickstore::Error
  }
  // Checks outside the try: an Error thrown here is a violation, not a rejection.
  try {
    bs::validateDims(h->dims, "fuzz.hdr");
  } catch (const bs::Error&) {
    __builtin_trap();
  }
  for (double s : h->spacing)
    if (!std::isfinite(s) || !(s > 0)) __builtin_trap();
  if (h->dataFile.empty()) __builtin_trap();
  if (!h->headerBytes && h->encoding != bs::detail::SidecarEncoding::kRaw) __builtin_trap();
  return 0;
}
