// The "raw" codec (numeric id 1): the payload is the brick's voxels verbatim.
// Layout in brickstore/FORMAT.md, "Brick payloads", section "raw".
//
// | parameter | values | default |
// |-----------|--------|---------|
// | (none)    |        |         |
#include <bit>
#include <cstring>
#include <memory>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>

#include "params.h"

namespace volstream::codec::detail {
namespace {

// Payloads are little-endian and voxels are in host order (codec.h), so the copy
// is the whole codec only on a little-endian host. Every platform volstream
// targets is one; a big-endian port would byte-swap here and in zstd_codec.cpp.
static_assert(std::endian::native == std::endian::little,
              "raw payloads are little-endian; a big-endian host needs a byte swap here");

class RawCodec final : public Codec {
 public:
  std::string_view id() const override { return "raw"; }
  bool lossless() const override { return true; }

  std::vector<std::byte> encode(const BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    if (voxels.size() != shape.byteSize())
      throw CodecError(Errc::kSizeMismatch, "raw: encode got " + std::to_string(voxels.size()) +
                                                " bytes for a " + shape.toString() + " brick (" +
                                                std::to_string(shape.byteSize()) + " bytes)");
    return {voxels.begin(), voxels.end()};
  }

  std::error_code decode(const BrickShape& shape, std::span<const std::byte> payload,
                         std::span<std::byte> out) const override {
    if (out.size() != shape.byteSize()) return Errc::kSizeMismatch;
    if (payload.size() < out.size()) return Errc::kTruncatedPayload;
    if (payload.size() > out.size()) return Errc::kTrailingBytes;
    if (!out.empty()) std::memcpy(out.data(), payload.data(), out.size());
    return {};
  }
};

}  // namespace

CodecRegistry::Entry rawCodecEntry() {
  return {
      .id = "raw",
      .numericId = 1,
      .summary = "uncompressed voxels (lossless)",
      .parameters = "none",
      .factory = [](const CodecParams& params) -> std::unique_ptr<Codec> {
        ParamReader("raw", params, {});  // raw takes no parameters: reject any
        return std::make_unique<RawCodec>();
      },
  };
}

}  // namespace volstream::codec::detail
