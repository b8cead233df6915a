// The built-in codecs. Numeric ids are stored per brick and never reused
// (brickstore/FORMAT.md ("Brick payloads")): 0 none (empty brick, no payload; reserved, not a codec),
// 1 raw, 2 zstd, 3 wavelet, 4 vq, 5 zfp, 6 constant.
#include <volstream/codec/codec.h>

namespace volstream::codec {
namespace detail {

// Each codec's entry (ids, parameter table, factory) lives beside its code.
CodecRegistry::Entry rawCodecEntry();
CodecRegistry::Entry zstdCodecEntry();
CodecRegistry::Entry waveletCodecEntry();
CodecRegistry::Entry zfpCodecEntry();
CodecRegistry::Entry vqCodecEntry();

}  // namespace detail

CodecRegistry CodecRegistry::withBuiltins() {
  CodecRegistry registry;
  registry.add(detail::rawCodecEntry());
  registry.add(detail::zstdCodecEntry());
  registry.add(detail::waveletCodecEntry());
  registry.add(detail::zfpCodecEntry());
  registry.add(detail::vqCodecEntry());
  return registry;
}

}  // namespace volstream::codec
