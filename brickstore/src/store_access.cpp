#include <volstream/brickstore/store_access.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>

namespace volstream::brickstore {

void readRegion(
    const Store& store, const codec::CodecRegistry& codecs, int level, const VoxelBox& box,
    const std::function<void(std::uint64_t, std::uint64_t, std::span<const std::byte>)>& fn) {
  const OctreeLayout& layout = store.layout();
  if (level < 0 || level >= layout.levelCount())
    throw Error(Errc::kInvalidArgument, fmt::format("{}: level {} does not exist (0..{})",
                                                    store.path(), level, layout.levelCount() - 1));
  const Dims& d = layout.levelDims(level);
  if (box.empty() || box.hi[0] > d.x || box.hi[1] > d.y || box.hi[2] > d.z)
    throw Error(Errc::kInvalidArgument,
                fmt::format("{}: box [{},{},{})..[{},{},{}) is empty or outside level {} ({})",
                            store.path(), box.lo[0], box.lo[1], box.lo[2], box.hi[0], box.hi[1],
                            box.hi[2], level, d.toString()));
  const std::uint32_t B = layout.brickSize(), A = layout.apron(), n = layout.storedEdge();
  const codec::BrickShape shape = store.brickShape();
  const std::size_t bpv = codec::bytesPerVoxel(shape.type);
  const std::uint64_t bx = box.hi[0] - box.lo[0], by = box.hi[1] - box.lo[1];
  std::vector<std::byte> brick(shape.byteSize());
  std::vector<std::byte> run;
  for (std::uint64_t k = box.lo[2] / B; k * B < box.hi[2]; ++k) {
    const std::uint64_t z0 = std::max(box.lo[2], k * B), z1 = std::min(box.hi[2], (k + 1) * B);
    run.assign((z1 - z0) * by * bx * bpv, std::byte{0});
    for (std::uint64_t j = box.lo[1] / B; j * B < box.hi[1]; ++j)
      for (std::uint64_t i = box.lo[0] / B; i * B < box.hi[0]; ++i) {
        const BrickKey key{std::uint32_t(level), std::uint32_t(i), std::uint32_t(j),
                           std::uint32_t(k)};
        BrickReadError why;
        if (auto ec = store.readBrick(key, codecs, brick, &why))
          throw Error(toErrc(ec), why.toString());
        const std::uint64_t x0 = std::max(box.lo[0], i * B), x1 = std::min(box.hi[0], (i + 1) * B);
        const std::uint64_t y0 = std::max(box.lo[1], j * B), y1 = std::min(box.hi[1], (j + 1) * B);
        for (std::uint64_t z = z0; z < z1; ++z)
          for (std::uint64_t y = y0; y < y1; ++y) {
            const std::size_t src =
                (((z - k * B + A) * n + (y - j * B + A)) * n + (x0 - i * B + A)) * bpv;
            const std::size_t dst =
                (((z - z0) * by + (y - box.lo[1])) * bx + (x0 - box.lo[0])) * bpv;
            std::memcpy(run.data() + dst, brick.data() + src, (x1 - x0) * bpv);
          }
      }
    fn(z0 - box.lo[2], z1 - z0, run);
  }
}

VerifyReport verifyStore(const Store& store, const codec::CodecRegistry& codecs,
                         const std::function<void(std::uint64_t, std::uint64_t)>& progress) {
  VerifyReport report;
  const OctreeLayout& layout = store.layout();
  const codec::BrickShape shape = store.brickShape();
  std::vector<std::byte> brick(shape.byteSize());
  const std::uint64_t total = layout.totalBricks();
  std::vector<int> lossless(256, -1);  // by numeric codec id: -1 unknown yet
  auto losslessCodec = [&](std::uint8_t id) {
    if (lossless[id] < 0) lossless[id] = codecs.findNumeric(id)->decoder->lossless() ? 1 : 0;
    return lossless[id] == 1;
  };
  auto fail = [&](const BrickKey& key, const std::string& why) {
    ++report.failures;
    if (!report.firstFailure) report.firstFailure = fmt::format("{}: {}", key.toString(), why);
  };
  for (std::uint64_t n = 0; n < total; ++n) {
    const BrickInfo& info = store.info(n);
    if (progress && n % 256 == 0) progress(n, total);
    if (info.empty()) continue;
    const BrickKey key = layout.keyAt(n);
    ++report.bricksChecked;
    report.bytesChecked += info.payloadSize;
    if (!codecs.findNumeric(info.codecId)) {
      fail(key, fmt::format("unknown codec id {}", info.codecId));
      continue;
    }
    BrickReadError why;
    if (auto ec = store.readBrick(key, codecs, brick, &why)) {
      // A brick whose apron is rebuilt fails with a broken neighbour too: the
      // neighbour's own check counts that payload once.
      if (why.key == key) fail(key, ec.message());
      continue;
    }
    // The decoded finite range must match the index (exact for lossless codecs;
    // the builder computes the range before encoding, so allow the lossy error).
    double lo = INFINITY, hi = -INFINITY;
    codec::visitVoxelType(shape.type, [&]<typename T>() {
      const T* v = reinterpret_cast<const T*>(brick.data());
      for (std::size_t i = 0; i < shape.voxelCount(); ++i) {
        if constexpr (std::is_floating_point_v<T>)
          if (!std::isfinite(v[i])) continue;
        lo = std::min(lo, double(v[i]));
        hi = std::max(hi, double(v[i]));
      }
    });
    if (losslessCodec(info.codecId) && std::isfinite(lo) &&
        (float(lo) != info.min || float(hi) != info.max))
      fail(key, fmt::format("decoded range [{}, {}] differs from the index [{}, {}]", lo, hi,
                            info.min, info.max));
  }
  if (progress) progress(total, total);
  return report;
}

}  // namespace volstream::brickstore
