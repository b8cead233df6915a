// Property: for every registered codec, decoding arbitrary bytes into a fixed
// brick shape never crashes, never reads outside the payload or writes outside
// the output, and either fails with a codec error code or fills exactly the
// output; for lossless codecs, encoding the input bytes (taken as a brick)
// decodes back to the same bytes, and encoding is deterministic; for the
// wavelet codec with its default max_error of 1 and entropy=octree (whose
// payloads are kind 4, the octree + range coder layout; the decoder takes
// every kind whatever the configuration), the same brick decodes within 1 of every voxel
// (non-finite f32 voxels bit for bit) and encoding is deterministic.
//
// Input: byte 0 selects the case (bits 0-2 codec configuration, bits 3-4 voxel
// type, bits 5-7 brick shape); the remaining bytes are the payload.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <span>
#include <vector>

#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/metrics.h>

namespace {

using volstream::codec::BrickShape;
using volstream::codec::Codec;
using volstream::codec::CodecRegistry;
using volstream::codec::VoxelType;

[[noreturn]] void propertyFailed(const char* what, const Codec& codec, const BrickShape& shape) {
  std::fprintf(stderr, "codec_decode_fuzz: %s (codec %s, shape %s)\n", what,
               std::string(codec.id()).c_str(), shape.toString().c_str());
  std::abort();
}

// Every registered codec with default parameters (trainable ones trained on a
// fixed sample; the wavelet codec with entropy=octree, its more intricate
// coder), plus non-default settings that change the payload layout.
const std::vector<std::unique_ptr<Codec>>& codecs() {
  static const std::vector<std::unique_ptr<Codec>> all = [] {
    const CodecRegistry registry = CodecRegistry::withBuiltins();
    std::vector<std::unique_ptr<Codec>> out;
    for (const std::string& id : registry.ids()) {
      std::unique_ptr<Codec> codec =
          id == "wavelet" ? registry.create(id, {{"entropy", "octree"}}) : registry.create(id);
      // A trainable codec (vq) decodes only with trained state: train it on a
      // fixed small sample (a ramp with a step), the same in every run.
      if (const auto request = codec->trainingRequest()) {
        const std::size_t edge = request->blockEdge, blockVoxels = edge * edge * edge;
        std::vector<std::byte> blocks(64 * blockVoxels);
        for (std::size_t i = 0; i < blocks.size(); ++i)
          blocks[i] = std::byte(std::uint8_t((i % blockVoxels) * 3 + (i / blockVoxels) * 7 +
                                             ((i % edge) >= edge / 2 ? 90 : 0)));
        codec = codec->trained(
            {.type = VoxelType::kU8, .blockEdge = request->blockEdge, .voxels = blocks});
      }
      out.push_back(std::move(codec));
    }
    if (registry.find("zstd")) out.push_back(registry.create("zstd", {{"shuffle", "0"}}));
    if (registry.find("wavelet")) out.push_back(registry.create("wavelet", {{"mode", "lossless"}}));
    if (registry.find("zfp")) out.push_back(registry.create("zfp", {{"rate", "4"}}));
    return out;
  }();
  return all;
}

constexpr VoxelType kTypes[] = {VoxelType::kU8, VoxelType::kU16, VoxelType::kI16, VoxelType::kF32};
constexpr std::uint32_t kShapes[][3] = {{1, 1, 1},  {5, 7, 3}, {2, 2, 2},    {8, 8, 8},
                                        {16, 4, 1}, {3, 1, 9}, {12, 12, 12}, {1, 1, 64}};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  const std::uint8_t selector = data[0];
  const auto& all = codecs();
  const Codec& codec = *all[(selector & 7u) % all.size()];
  const auto* dims = kShapes[selector >> 5];
  const BrickShape shape{kTypes[(selector >> 3) & 3u], dims[0], dims[1], dims[2]};
  // libFuzzer's buffer is exactly `size` bytes on the heap, so ASan flags any read
  // past the payload; the outputs are exactly shape.byteSize() for the same reason.
  const std::span<const std::byte> payload(reinterpret_cast<const std::byte*>(data) + 1, size - 1);

  // Decode twice into differently pre-filled outputs: a success must write every byte.
  std::vector<std::byte> a(shape.byteSize(), std::byte{0x00});
  std::vector<std::byte> b(shape.byteSize(), std::byte{0xFF});
  const std::error_code ea = codec.decode(shape, payload, a);
  const std::error_code eb = codec.decode(shape, payload, b);
  if (ea != eb) propertyFailed("decoding the same payload twice disagreed", codec, shape);
  if (ea && ea.category() != volstream::codec::errorCategory())
    propertyFailed("decode failed with a foreign error code", codec, shape);
  if (!ea && a != b)
    propertyFailed("a successful decode left output bytes unwritten", codec, shape);

  // The payload bytes, repeated to fill the brick, as voxels.
  std::vector<std::byte> voxels(shape.byteSize());
  for (std::size_t i = 0; i < voxels.size() && !payload.empty(); ++i)
    voxels[i] = payload[i % payload.size()];
  // Round trips: encoding is deterministic and decodes; lossless codecs give
  // the bytes back, the max_error-1 wavelet stays within 1 of every voxel.
  const bool boundedWavelet = codec.id() == "wavelet" && !codec.lossless();
  if (codec.lossless() || boundedWavelet) {
    const std::vector<std::byte> encoded = codec.encode(shape, voxels);
    if (codec.encode(shape, voxels) != encoded)
      propertyFailed("encode is not deterministic", codec, shape);
    std::vector<std::byte> decoded(shape.byteSize());
    if (codec.decode(shape, encoded, decoded))
      propertyFailed("decode of an encoded brick failed", codec, shape);
    if (codec.lossless() && decoded != voxels)
      propertyFailed("lossless round trip changed bytes", codec, shape);
    if (boundedWavelet) {
      const volstream::codec::BrickError err =
          volstream::codec::measureError(shape, voxels, decoded);
      if (!(err.maxAbsError <= 1.0) || err.nanMismatches || err.infMismatches)
        propertyFailed("max_error 1 exceeded", codec, shape);
    }
  }
  return 0;
}
