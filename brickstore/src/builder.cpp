// The streaming brick builder (course notes ch. 46 "Bricking" with overlap,
// ch. 47 octree multi-resolution built bottom-up by merging 2x2x2 voxels).
//
// Up to three passes over the source, each slab by slab in ascending z (four
// for a trainable codec), the next slab read on its own thread while the
// current one is processed:
//   1. scan   - the volume minimum, the default background (skipped when the
//               background is given or the source defines one);
//   1b. train - only for a codec that needs training (vq, course ch. 48.3): a
//               reservoir sample of the level-0 blocks it asks for trains it;
//               the trained codec encodes every level and its state goes into
//               the store's codec-state section (FORMAT.md "Codec state");
//   2. build  - level-0 slices flow into a chain of LevelStages. Each stage keeps
//               a window of B + 2A slices of its level, cuts a row of bricks
//               (with aprons, clamped at the volume border) as soon as the window
//               holds it, and feeds 2x2x2 box-filtered slices to the next stage.
//               Bricks are stats'ed, encoded in parallel and appended in order.
//               For integer voxels and lossless codecs the build pass also
//               measures the errors of levels >= 1 (a decoded brick is then the
//               level's own voxels): each voxel of level L >= 1 carries the
//               moments of the level-0 voxels it stands for (min, max, sum,
//               sum of squares, merged 2x2x2 like the voxels), which give the
//               exact max and squared error against it (see Footprint).
//   3. errors - otherwise (f32, lossy codecs) every level-0 voxel is compared
//               with the decoded voxel of each level >= 1 that stands for it
//               (brick rows are decoded from the temporary store), giving exact
//               per-brick max and RMS errors.
// Memory is bounded by the level windows (about 1.4 (B+2A+2) slices of level 0,
// plus three footprint slices per level when the errors are folded in) and two
// source slabs, independent of the volume's depth.
#include <volstream/brickstore/builder.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstring>
#include <deque>
#include <future>
#include <limits>
#include <memory>
#include <optional>
#include <span>
#include <thread>
#include <type_traits>
#include <vector>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <volstream/brickstore/errc.h>
#include <volstream/brickstore/octree_layout.h>
#include <volstream/brickstore/store.h>
#include <volstream/brickstore/volume_stats.h>
#include <volstream/codec/check.h>
#include <volstream/codec/worker_pool.h>

#include "file_io.h"
#include "store_format.h"
#include "store_writer.h"

namespace volstream::brickstore {
namespace {

using Clock = std::chrono::steady_clock;
using codec::WorkerPool;

template <typename T>
bool isFiniteValue(T v) {
  if constexpr (std::is_floating_point_v<T>)
    return std::isfinite(v);
  else
    return true;
}

template <typename T>
T fromDouble(double v) {
  if constexpr (std::is_floating_point_v<T>)
    return T(v);
  else
    return T(std::clamp(std::round(v), double(std::numeric_limits<T>::lowest()),
                        double(std::numeric_limits<T>::max())));
}

/// The level filter (FORMAT.md "Levels"): the mean of the 2x2x2 level-L voxels
/// (indices clamped to the level, so an odd last plane is averaged with itself),
/// over the finite ones; integers round half away from zero. If none of the 8
/// is finite, the first of them in x, y, z order.
template <typename T>
T boxFilter(const T* const v[8]) {
  double sum = 0;
  int n = 0;
  for (int c = 0; c < 8; ++c)
    if (isFiniteValue(*v[c])) {
      sum += double(*v[c]);
      ++n;
    }
  if (n == 0) return *v[0];
  return fromDouble<T>(sum / n);
}

/// A free list of equally used byte buffers: the slices of the level windows
/// come and go once per slice, and fresh allocations of that size cost page
/// faults and zero-filling. Buffers are only acquired and released on the
/// thread that drives the build.
class BufferPool {
 public:
  using Buffer = std::shared_ptr<std::vector<std::byte>>;
  /// A buffer of `size` bytes, contents unspecified; it returns to the pool
  /// when its last owner lets go. The pool must outlive every buffer.
  Buffer acquire(std::size_t size) {
    std::unique_ptr<std::vector<std::byte>> v;
    for (std::size_t n = free_.size(); n-- > 0;)
      if (free_[n]->size() == size) {
        v = std::move(free_[n]);
        free_[n] = std::move(free_.back());
        free_.pop_back();
        break;
      }
    if (!v) v = std::make_unique<std::vector<std::byte>>(size);
    return Buffer(v.release(), [this](std::vector<std::byte>* b) { free_.emplace_back(b); });
  }

 private:
  std::vector<std::unique_ptr<std::vector<std::byte>>> free_;
};

/// The range of n integers, widened into the caller's lo and hi. Written with
/// GCC/Clang vector types: -O2's cheap vectoriser leaves the plain loop scalar,
/// and an empty brick's range is most of its cost.
template <typename T>
void integerRange(const T* v, std::size_t n, T& lo, T& hi) {
  constexpr std::size_t kLanes = 32 / sizeof(T);
  using Vec [[gnu::vector_size(32)]] = T;
  std::size_t i = 0;
  if (n >= kLanes) {
    Vec vlo, vhi, x;
    std::memcpy(&vlo, v, sizeof(Vec));
    vhi = vlo;
    for (i = kLanes; i + kLanes <= n; i += kLanes) {
      std::memcpy(&x, v + i, sizeof(Vec));
      vlo = x < vlo ? x : vlo;
      vhi = x > vhi ? x : vhi;
    }
    for (std::size_t k = 0; k < kLanes; ++k) {
      lo = std::min(lo, T(vlo[k]));
      hi = std::max(hi, T(vhi[k]));
    }
  }
  for (; i < n; ++i) {
    lo = std::min(lo, v[i]);
    hi = std::max(hi, v[i]);
  }
}

struct Slice {
  std::uint64_t z = 0;
  BufferPool::Buffer bytes;  // typed as T by the stage; shared by the window and pendingEven
  // Levels >= 1 when the errors are folded into the build: one Footprint per
  // voxel (null otherwise).
  BufferPool::Buffer footprint;
};

/// Reads a source slab by slab in ascending z, each next slab on its own
/// thread while the caller works on the current one (two slab buffers).
class SlabReader {
 public:
  SlabReader(VolumeSource& source, std::uint64_t slabSlices)
      : source_(source), slabSlices_(slabSlices) {
    // Uninitialised: readSlab writes every byte before it is read.
    for (auto& b : slabs_) b.reset(new std::byte[slabSlices * source.desc().sliceBytes()]);
    start(0);
  }
  ~SlabReader() {
    if (pending_.valid()) pending_.wait();  // the thread uses the buffers
  }
  SlabReader(const SlabReader&) = delete;
  SlabReader& operator=(const SlabReader&) = delete;

  /// The slab at z0 (the one after the previous call's), rethrowing what the
  /// source threw; valid until the next call.
  std::span<const std::byte> next(std::uint64_t z0) {
    VS_CHECK_EQ(z0, nextZ_);
    VS_CHECK(pending_.valid());
    pending_.get();
    const VolumeDesc& desc = source_.desc();
    const std::uint64_t count = std::min(slabSlices_, desc.dims.z - z0);
    const std::byte* slab = slabs_[current_].get();
    current_ ^= 1;
    start(z0 + count);
    return std::span(slab, count * desc.sliceBytes());
  }

 private:
  void start(std::uint64_t z0) {
    nextZ_ = z0;
    const VolumeDesc& desc = source_.desc();
    if (z0 >= desc.dims.z) return;
    const std::uint64_t count = std::min(slabSlices_, desc.dims.z - z0);
    std::byte* slab = slabs_[current_].get();
    pending_ = std::async(std::launch::async, [this, z0, count, slab] {
      source_.readSlab(z0, count, std::span(slab, count * source_.desc().sliceBytes()));
    });
  }

  VolumeSource& source_;
  std::uint64_t slabSlices_;
  std::array<std::unique_ptr<std::byte[]>, 2> slabs_;
  std::size_t current_ = 0;
  std::uint64_t nextZ_ = 0;
  std::future<void> pending_;
};

/// One of the build's brick encoders and its registry id. A build has one, or
/// for BuildOptions::codec == kAutoCodec several, of which each brick keeps the
/// smallest payload.
struct BrickEncoder {
  const codec::Codec* codec = nullptr;
  std::uint8_t id = 0;
};

/// Per-brick results of a row, produced by workers, written in order.
struct BrickResult {
  BrickInfo info;
  std::vector<std::byte> payload;
};

template <typename T>
class Builder {
 public:
  /// With `foldErrors` (see canFoldErrors) the build pass also measures the
  /// errors of levels >= 1 and measureErrors must not be called.
  Builder(VolumeSource& source, const OctreeLayout& layout, std::vector<BrickEncoder> encoders,
          double background, detail::StoreWriter& writer, WorkerPool& pool, bool foldErrors,
          ApronCoding apronCoding)
      : source_(source),
        layout_(layout),
        encoders_(std::move(encoders)),
        payloadApron_(apronCoding == ApronCoding::kRebuilt ? 0 : layout.apron()),
        background_(fromDouble<T>(background)),
        writer_(writer),
        pool_(pool),
        foldErrors_(foldErrors),
        levelErrors_(std::size_t(layout.levelCount())),
        errorRows_(std::size_t(layout.levelCount())) {
    for (int L = 0; L < layout.levelCount(); ++L) stages_.push_back(Stage{L, {}, 0, {}});
  }

  /// Whether the build pass can measure the errors of levels >= 1 itself: the
  /// voxels are integers (so the moments are exact), every encoder is lossless
  /// (so a decoded brick is the level's voxels), and no footprint's sum of
  /// squares can overflow 64 bits.
  static bool canFoldErrors(const OctreeLayout& layout, const std::vector<BrickEncoder>& encoders) {
    if constexpr (std::is_floating_point_v<T>) {
      return false;
    } else {
      for (const BrickEncoder& e : encoders)
        if (!e.codec->lossless()) return false;
      const int top = layout.levelCount() - 1;
      const Dims& d = layout.dims();
      const std::uint64_t step = std::uint64_t(1) << top;
      const double footprint =
          double(std::min(step, d.x)) * double(std::min(step, d.y)) * double(std::min(step, d.z));
      const double peak = std::max(std::abs(double(std::numeric_limits<T>::lowest())),
                                   double(std::numeric_limits<T>::max()));
      return footprint * peak * peak < 0x1p63;
    }
  }

  /// Bytes of the footprint slices a folded build holds: the pending even
  /// slice, the current one and the next level's in the making, per level >= 1.
  static std::uint64_t footprintBytes(const OctreeLayout& layout) {
    std::uint64_t bytes = 0;
    for (int L = 1; L < layout.levelCount(); ++L)
      bytes += 3 * layout.levelDims(L).x * layout.levelDims(L).y * sizeof(Footprint);
    return bytes;
  }

  /// Pass 2; also gathers the level-0 value range for the header.
  void build(std::uint64_t slabSlices, const std::function<void(std::uint64_t)>& progress,
             const std::atomic<bool>* cancel) {
    const VolumeDesc& desc = source_.desc();
    const std::uint64_t sliceBytes = desc.sliceBytes();
    SlabReader reader(source_, slabSlices);
    for (std::uint64_t z0 = 0; z0 < desc.dims.z; z0 += slabSlices) {
      if (cancel && cancel->load()) throw Error(Errc::kCancelled, "build cancelled");
      const std::span<const std::byte> slab = reader.next(z0);
      const std::uint64_t count = slab.size() / sliceBytes;
      for (std::uint64_t s = 0; s < count; ++s) {
        Slice slice{z0 + s, buffers_.acquire(sliceBytes), nullptr};
        std::memcpy(slice.bytes->data(), slab.data() + s * sliceBytes, sliceBytes);
        accumulateHeaderStats(slice);
        push(0, std::move(slice));
      }
      if (progress) progress((z0 + count) * desc.sliceVoxels());
    }
    if (foldErrors_)
      for (int L = 1; L < layout_.levelCount(); ++L) {
        const ErrorRow& er = errorRows_[std::size_t(L)];
        levelErrors_[std::size_t(L)].rmsError =
            er.levelCount ? float(std::sqrt(er.levelSumSq / double(er.levelCount))) : 0.f;
      }
  }

  /// Pass 3: exact errors of levels >= 1 against the level-0 voxels.
  void measureErrors(std::uint64_t slabSlices, const std::function<void(std::uint64_t)>& progress,
                     const std::atomic<bool>* cancel, const codec::CodecRegistry& codecs);

  /// Levels >= 1 record NaN errors ("not measured", FORMAT.md "Brick entry").
  void markErrorsUnmeasured() {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    for (std::uint64_t n = layout_.firstIndexOfLevel(1); n < layout_.totalBricks(); ++n)
      writer_.entries()[n].maxError = writer_.entries()[n].rmsError = nan;
    for (int L = 1; L < layout_.levelCount(); ++L)
      levelErrors_[std::size_t(L)].maxError = levelErrors_[std::size_t(L)].rmsError = nan;
  }

  const std::vector<LevelInfo>& levelErrors() const { return levelErrors_; }
  double valueMin() const { return finiteCount_ ? min_ : 0.0; }
  double valueMax() const { return finiteCount_ ? max_ : 0.0; }
  std::uint64_t nanCount() const { return nanCount_; }
  std::uint64_t infCount() const { return infCount_; }

 private:
  struct Stage {
    int level;
    std::deque<Slice> window;
    std::uint32_t nextRow;
    Slice pendingEven;  // slice 2s awaiting 2s+1 for the next level
  };

  /// The moments of the level-0 voxels a voxel of level L >= 1 stands for (its
  /// footprint: the p with p >> L equal to its position, FORMAT.md "Brick
  /// entry"). For any value b they give the footprint's error sums exactly:
  ///   max |a - b| = max(hi - b, b - lo),
  ///   sum (a - b)^2 = sumSq - 2 b sum + n b^2   (n: the footprint's size),
  /// so the error of a level-L voxel needs neither the level-0 voxels (gone
  /// from the window long before the coarse brick is cut) nor a second pass.
  struct Footprint {
    T lo, hi;
    std::int64_t sum;
    std::uint64_t sumSq;
  };

  /// A level's error sums for the bricks of the row being measured; exact
  /// integers, so the order in which threads add to them does not matter.
  struct ErrorRow {
    std::vector<std::int64_t> maxAbs;
    std::vector<unsigned __int128> sumSq;
    std::vector<std::uint64_t> count;
    double levelSumSq = 0;  // over the flushed bricks, in index order
    std::uint64_t levelCount = 0;
  };

  void accumulateHeaderStats(const Slice& slice) {
    const T* v = reinterpret_cast<const T*>(slice.bytes->data());
    const std::size_t n = slice.bytes->size() / sizeof(T);
    if constexpr (!std::is_floating_point_v<T>) {
      // Every integer is finite: a plain, vectorised min/max.
      if (n == 0) return;
      T lo = v[0], hi = v[0];
      integerRange(v, n, lo, hi);
      min_ = std::min(min_, double(lo));
      max_ = std::max(max_, double(hi));
      finiteCount_ += n;
      return;
    }
    for (std::size_t i = 0; i < n; ++i) {
      if constexpr (std::is_floating_point_v<T>) {
        if (std::isnan(v[i])) {
          ++nanCount_;
          continue;
        }
        if (std::isinf(v[i])) {
          ++infCount_;
          continue;
        }
      }
      min_ = std::min(min_, double(v[i]));
      max_ = std::max(max_, double(v[i]));
      ++finiteCount_;
    }
  }

  void push(int level, Slice&& slice) {
    Stage& st = stages_[std::size_t(level)];
    const Dims& d = layout_.levelDims(level);
    // Before the row is cut (emitRow keeps these errors): its errors are
    // complete with the row's last slice, which comes no later than the cut.
    if (foldErrors_ && level >= 1) accumulateErrors(level, slice);
    if (level + 1 < layout_.levelCount()) {
      if (slice.z % 2 == 0) {
        st.pendingEven = slice;
        if (slice.z + 1 == d.z) push(level + 1, downsample(level, st.pendingEven, nullptr));
      } else {
        push(level + 1, downsample(level, st.pendingEven, &slice));
        st.pendingEven = {};
      }
    }
    slice.footprint.reset();  // only the next level needs it
    st.window.push_back(std::move(slice));
    const std::uint32_t B = layout_.brickSize(), A = layout_.apron();
    const std::uint32_t rows = layout_.bricksPerAxis(level)[2];
    while (st.nextRow < rows) {
      const std::uint64_t needed =
          std::min<std::uint64_t>(std::uint64_t(st.nextRow + 1) * B + A, d.z) - 1;
      if (st.window.back().z < needed) break;
      emitRow(level, st.nextRow);
      ++st.nextRow;
      const std::uint64_t keepFrom =
          std::uint64_t(st.nextRow) * B >= A ? std::uint64_t(st.nextRow) * B - A : 0;
      while (!st.window.empty() && st.window.front().z < keepFrom) st.window.pop_front();
    }
  }

  /// The next level's slice from slices 2s and 2s+1 of this one (`odd` null:
  /// the last plane, averaged with itself), in parallel over rows; with folded
  /// errors also its footprints, merged from the distinct voxels only.
  Slice downsample(int level, const Slice& even, const Slice* odd) {
    const Dims& d = layout_.levelDims(level);
    const Dims& dn = layout_.levelDims(level + 1);
    Slice out{even.z / 2, buffers_.acquire(dn.x * dn.y * sizeof(T)), nullptr};
    if (foldErrors_) out.footprint = buffers_.acquire(dn.x * dn.y * sizeof(Footprint));
    const T* a = reinterpret_cast<const T*>(even.bytes->data());
    const T* b = reinterpret_cast<const T*>((odd ? *odd : even).bytes->data());
    T* o = reinterpret_cast<T*>(out.bytes->data());
    pool_.parallelChunks(dn.y, kRowsPerTask, [&](std::size_t yBegin, std::size_t yEnd) {
      for (std::uint64_t y = yBegin; y < yEnd; ++y) {
        const std::uint64_t y0 = 2 * y, y1 = std::min(2 * y + 1, d.y - 1);
        const T *a0 = a + y0 * d.x, *a1 = a + y1 * d.x, *b0 = b + y0 * d.x, *b1 = b + y1 * d.x;
        T* dst = o + y * dn.x;
        for (std::uint64_t x = 0; x < dn.x; ++x) {
          const std::uint64_t x0 = 2 * x, x1 = std::min(2 * x + 1, d.x - 1);
          if constexpr (std::is_floating_point_v<T>) {
            const T* v[8] = {a0 + x0, a0 + x1, a1 + x0, a1 + x1,
                             b0 + x0, b0 + x1, b1 + x0, b1 + x1};
            dst[x] = boxFilter<T>(v);
          } else {
            // boxFilter for integers, without the doubles: the sum of 8 is
            // exact and rounding sum / 8 half away from zero is (|sum| + 4) / 8.
            const std::int64_t sum =
                std::int64_t(a0[x0]) + a0[x1] + a1[x0] + a1[x1] + b0[x0] + b0[x1] + b1[x0] + b1[x1];
            dst[x] = T(sum >= 0 ? (sum + 4) >> 3 : -((-sum + 4) >> 3));
          }
        }
        if (foldErrors_) mergeFootprints(level, even, odd, y, out);
      }
    });
    return out;
  }

  /// Row y of the footprints of `out` (level + 1): from the level-0 voxels of
  /// `even` and `odd` when level is 0, else from their footprints. Clamped
  /// duplicates at an odd border are counted once.
  void mergeFootprints(int level, const Slice& even, const Slice* odd, std::uint64_t y,
                       Slice& out) const {
    if constexpr (!std::is_floating_point_v<T>) {
      const Dims& d = layout_.levelDims(level);
      const Dims& dn = layout_.levelDims(level + 1);
      Footprint* dst = reinterpret_cast<Footprint*>(out.footprint->data()) + y * dn.x;
      const bool twoY = 2 * y + 1 < d.y;
      const std::uint64_t rows[2] = {2 * y * d.x, (2 * y + 1) * d.x};
      const Slice* planes[2] = {&even, odd};
      const int nPlanes = odd ? 2 : 1, nRows = twoY ? 2 : 1;
      if (level == 0) {
        std::uint64_t x = 0;
        if (odd && twoY) {
          // The common case, all 8 voxels distinct, unrolled.
          const T* v[4] = {reinterpret_cast<const T*>(even.bytes->data()) + rows[0],
                           reinterpret_cast<const T*>(even.bytes->data()) + rows[1],
                           reinterpret_cast<const T*>(odd->bytes->data()) + rows[0],
                           reinterpret_cast<const T*>(odd->bytes->data()) + rows[1]};
          for (; 2 * x + 1 < d.x; ++x) {
            T lo = v[0][2 * x], hi = lo;
            std::int64_t sum = 0;
            std::uint64_t sumSq = 0;
            for (int r = 0; r < 4; ++r)
              for (int c = 0; c < 2; ++c) {
                const T a = v[r][2 * x + c];
                lo = std::min(lo, a);
                hi = std::max(hi, a);
                sum += a;
                sumSq += std::uint64_t(std::int64_t(a) * a);
              }
            dst[x] = {lo, hi, sum, sumSq};
          }
        }
        for (; x < dn.x; ++x) {
          const bool twoX = 2 * x + 1 < d.x;
          T lo = std::numeric_limits<T>::max(), hi = std::numeric_limits<T>::lowest();
          std::int64_t sum = 0;
          std::uint64_t sumSq = 0;
          for (int p = 0; p < nPlanes; ++p)
            for (int r = 0; r < nRows; ++r) {
              const T* v = reinterpret_cast<const T*>(planes[p]->bytes->data()) + rows[r] + 2 * x;
              for (int c = 0; c < (twoX ? 2 : 1); ++c) {
                lo = std::min(lo, v[c]);
                hi = std::max(hi, v[c]);
                sum += v[c];
                sumSq += std::uint64_t(std::int64_t(v[c]) * v[c]);
              }
            }
          dst[x] = {lo, hi, sum, sumSq};
        }
      } else {
        for (std::uint64_t x = 0; x < dn.x; ++x) {
          const bool twoX = 2 * x + 1 < d.x;
          Footprint f{std::numeric_limits<T>::max(), std::numeric_limits<T>::lowest(), 0, 0};
          for (int p = 0; p < nPlanes; ++p)
            for (int r = 0; r < nRows; ++r) {
              const Footprint* v =
                  reinterpret_cast<const Footprint*>(planes[p]->footprint->data()) + rows[r] +
                  2 * x;
              for (int c = 0; c < (twoX ? 2 : 1); ++c) {
                f.lo = std::min(f.lo, v[c].lo);
                f.hi = std::max(f.hi, v[c].hi);
                f.sum += v[c].sum;
                f.sumSq += v[c].sumSq;
              }
            }
          dst[x] = f;
        }
      }
    }
  }

  /// Adds level-L slice `slice`'s voxels against their footprints to the
  /// error sums of its brick row, in parallel over brick rows j (each task
  /// owns its bricks), and flushes the row after its last slice.
  void accumulateErrors(int level, const Slice& slice) {
    if constexpr (!std::is_floating_point_v<T>) {
      const Dims& d = layout_.levelDims(level);
      const Dims& d0 = layout_.dims();
      const std::uint32_t B = layout_.brickSize();
      const auto& nb = layout_.bricksPerAxis(level);
      const std::uint64_t step = std::uint64_t(1) << level;  // level-0 voxels per axis
      ErrorRow& er = errorRows_[std::size_t(level)];
      const std::uint32_t k = std::uint32_t(slice.z / B);
      if (slice.z % B == 0) {
        const std::size_t bricks = std::size_t(nb[0]) * nb[1];
        er.maxAbs.assign(bricks, 0);
        er.sumSq.assign(bricks, 0);
        er.count.assign(bricks, 0);
      }
      const std::uint64_t cz = std::min(step, d0.z - slice.z * step);
      const T* values = reinterpret_cast<const T*>(slice.bytes->data());
      const Footprint* prints = reinterpret_cast<const Footprint*>(slice.footprint->data());
      pool_.parallelFor(nb[1], [&](std::size_t j) {
        const std::uint64_t yEnd = std::min<std::uint64_t>((j + 1) * B, d.y);
        for (std::uint64_t y = j * B; y < yEnd; ++y) {
          const std::uint64_t cyz = std::min(step, d0.y - y * step) * cz;
          const T* v = values + y * d.x;
          const Footprint* f = prints + y * d.x;
          for (std::uint32_t i = 0; i < nb[0]; ++i) {
            const std::uint64_t xBegin = std::uint64_t(i) * B;
            const std::uint64_t xEnd = std::min<std::uint64_t>(xBegin + B, d.x);
            std::int64_t maxAbs = 0;
            __int128 sumSq = 0;
            std::uint64_t count = 0;
            for (std::uint64_t x = xBegin; x < xEnd; ++x) {
              const std::int64_t b = v[x];
              const std::int64_t n = std::int64_t(std::min(step, d0.x - x * step) * cyz);
              maxAbs = std::max({maxAbs, std::int64_t(f[x].hi) - b, b - std::int64_t(f[x].lo)});
              sumSq += __int128(f[x].sumSq) - __int128(2 * b) * f[x].sum + __int128(n * b) * b;
              count += std::uint64_t(n);
            }
            const std::size_t bi = j * nb[0] + i;
            er.maxAbs[bi] = std::max(er.maxAbs[bi], maxAbs);
            er.sumSq[bi] += (unsigned __int128)(sumSq);
            er.count[bi] += count;
          }
        }
      });
      if (slice.z + 1 == std::min<std::uint64_t>(std::uint64_t(k + 1) * B, d.z)) {
        // The row is complete: its bricks' errors, and the level's sums in
        // brick index order (as the error pass adds them).
        std::vector<BrickInfo>& entries = writer_.entries();
        LevelInfo& le = levelErrors_[std::size_t(level)];
        for (std::size_t bi = 0; bi < er.maxAbs.size(); ++bi) {
          BrickInfo& info = entries[layout_.linearIndex(
              {std::uint32_t(level), std::uint32_t(bi % nb[0]), std::uint32_t(bi / nb[0]), k})];
          const double sumSq = double(er.sumSq[bi]);
          info.maxError = float(double(er.maxAbs[bi]));
          info.rmsError = er.count[bi] ? float(std::sqrt(sumSq / double(er.count[bi]))) : 0.f;
          le.maxError = std::max(le.maxError, info.maxError);
          er.levelSumSq += sumSq;
          er.levelCount += er.count[bi];
        }
      }
    }
  }

  void emitRow(int level, std::uint32_t k) {
    const Stage& st = stages_[std::size_t(level)];
    const auto& nb = layout_.bricksPerAxis(level);
    const std::size_t count = std::size_t(nb[0]) * nb[1];
    std::vector<BrickResult> results(count);
    pool_.parallelFor(count, [&](std::size_t n) {
      const BrickKey key{std::uint32_t(level), std::uint32_t(n % nb[0]), std::uint32_t(n / nb[0]),
                         k};
      results[n] = makeBrick(st, key);
    });
    LevelInfo& errors = levelErrors_[std::size_t(level)];
    for (std::size_t n = 0; n < count; ++n) {
      const BrickKey key{std::uint32_t(level), std::uint32_t(n % nb[0]), std::uint32_t(n / nb[0]),
                         k};
      if (foldErrors_ && level >= 1) {  // measured by accumulateErrors already
        results[n].info.maxError = writer_.entry(key).maxError;
        results[n].info.rmsError = writer_.entry(key).rmsError;
      }
      writer_.entry(key) = results[n].info;
      if (!results[n].payload.empty()) writer_.writePayload(key, results[n].payload);
      if (level == 0) {
        errors.maxError = std::max(errors.maxError, results[n].info.maxError);
        level0SumSq_ += double(results[n].info.rmsError) * results[n].info.rmsError *
                        double(layout_.interiorBox(key).voxelCount());
      }
    }
    if (level == 0)
      errors.rmsError = float(std::sqrt(level0SumSq_ / double(layout_.dims().voxelCount())));
  }

  BrickResult makeBrick(const Stage& st, const BrickKey& key) const {
    const Dims& d = layout_.levelDims(int(key.level));
    const std::int64_t B = layout_.brickSize(), A = layout_.apron();
    const std::uint32_t n = layout_.storedEdge();
    const codec::BrickShape shape{codec::VoxelType(typeOf()), n, n, n};
    // Every stored voxel is written below: a per-thread scratch brick saves an
    // allocation and a zero-fill per brick.
    thread_local std::vector<std::byte> scratch;
    if (scratch.size() != shape.byteSize()) scratch.resize(shape.byteSize());
    const std::span<std::byte> bytes(scratch);
    T* out = reinterpret_cast<T*>(bytes.data());
    auto clampTo = [](std::int64_t v, std::uint64_t size) {
      return std::uint64_t(std::clamp<std::int64_t>(v, 0, std::int64_t(size) - 1));
    };
    // Gather rows: the x range inside the level is one memcpy, the clamped
    // apron columns outside it are copies of the border voxel.
    const std::int64_t x0 = std::int64_t(key.i) * B - A;
    const std::uint64_t uIn0 = std::uint64_t(std::clamp<std::int64_t>(-x0, 0, n));
    const std::uint64_t uIn1 =
        std::uint64_t(std::clamp<std::int64_t>(std::int64_t(d.x) - x0, 0, n));
    const std::uint64_t windowZ0 = st.window.front().z;
    for (std::uint32_t w = 0; w < n; ++w) {
      const std::uint64_t z = clampTo(std::int64_t(key.k) * B - A + w, d.z);
      VS_CHECK_GE(z, windowZ0);
      const T* slice = reinterpret_cast<const T*>(st.window.at(z - windowZ0).bytes->data());
      for (std::uint32_t v = 0; v < n; ++v) {
        const T* row = slice + clampTo(std::int64_t(key.j) * B - A + v, d.y) * d.x;
        T* dst = out + (std::size_t(w) * n + v) * n;
        std::fill(dst, dst + uIn0, row[0]);
        if (uIn1 > uIn0)
          std::memcpy(dst + uIn0, row + (x0 + std::int64_t(uIn0)), (uIn1 - uIn0) * sizeof(T));
        std::fill(dst + std::max(uIn0, uIn1), dst + n, row[d.x - 1]);
      }
    }

    BrickResult r;
    BrickInfo& info = r.info;
    // Range over every stored voxel (what a sampler may touch), mean over the
    // interior voxels inside the volume.
    const std::size_t count = shape.voxelCount();
    T lo = std::numeric_limits<T>::max(), hi = std::numeric_limits<T>::lowest();
    auto findRange = [&] {
      if constexpr (!std::is_floating_point_v<T>) {
        integerRange(out, count, lo, hi);
        return;
      }
      for (std::size_t i = 0; i < count; ++i) {
        if (!isFiniteValue(out[i])) continue;
        lo = std::min(lo, out[i]);
        hi = std::max(hi, out[i]);
      }
    };
    bool allBackground = true;
    if constexpr (std::is_floating_point_v<T>) {
      for (std::size_t i = 0; i < count; ++i)
        allBackground &= std::memcmp(&out[i], &background_, sizeof(T)) == 0;
      if (!allBackground) findRange();
    } else {
      // Integers: every voxel equals the background exactly when the range
      // is that one value.
      findRange();
      allBackground = lo == hi && lo == background_;
    }
    if (allBackground) {
      info.codecId = kEmptyCodecId;
      info.min = info.max = info.mean = float(background_);
      return r;
    }
    const bool anyFinite = lo <= hi;
    double sum = 0;
    std::uint64_t finite = 0;
    const VoxelBox interior = layout_.interiorBox(key);
    const std::uint64_t width = interior.hi[0] - interior.lo[0];
    for (std::uint64_t z = interior.lo[2]; z < interior.hi[2]; ++z)
      for (std::uint64_t y = interior.lo[1]; y < interior.hi[1]; ++y) {
        const T* src = out + ((z - interior.lo[2] + A) * n + (y - interior.lo[1] + A)) * n + A;
        if constexpr (std::is_floating_point_v<T>) {
          double rowSum = 0;
          for (std::uint64_t x = 0; x < width; ++x)
            if (isFiniteValue(src[x])) {
              rowSum += double(src[x]);
              ++finite;
            }
          sum += rowSum;
        } else {
          // The double sums of integers below 2^53 are exact: an integer sum
          // gives the same value.
          std::int64_t rowSum = 0;
          for (std::uint64_t x = 0; x < width; ++x) rowSum += src[x];
          sum += double(rowSum);
          finite += width;
        }
      }
    info.min = anyFinite ? float(lo) : 0.f;
    info.max = anyFinite ? float(hi) : 0.f;
    info.mean = finite ? float(sum / double(finite)) : 0.f;
    // What the payload codes: the whole stored brick, or its B^3 interior
    // when readers rebuild the apron from the neighbours.
    const codec::BrickShape coded = payloadShape();
    std::span<const std::byte> codedBytes = bytes;
    if (payloadApron_ != A) {
      thread_local std::vector<std::byte> interiorScratch;
      interiorScratch.resize(coded.byteSize());
      T* dst = reinterpret_cast<T*>(interiorScratch.data());
      for (std::int64_t z = 0; z < B; ++z)
        for (std::int64_t y = 0; y < B; ++y)
          std::memcpy(dst + (z * B + y) * B, out + ((z + A) * n + (y + A)) * n + A, B * sizeof(T));
      codedBytes = interiorScratch;
    }
    // The smallest payload of the build's encoders (the first of equal sizes).
    const BrickEncoder* chosen = nullptr;
    for (const BrickEncoder& e : encoders_) {
      std::vector<std::byte> payload = e.codec->encode(coded, codedBytes);
      if (!chosen || payload.size() < r.payload.size()) {
        r.payload = std::move(payload);
        chosen = &e;
      }
    }
    info.codecId = chosen->id;
    // Encoders return their worst-case capacity (the zstd bound: the whole
    // brick); a row holds its payloads until they are written, so keep only
    // what they use. This also hands the large buffer straight back to this
    // thread's allocator for the next brick instead of freeing a row of them.
    r.payload.shrink_to_fit();
    if (key.level == 0 && !chosen->codec->lossless())
      measureCodecError(key, *chosen->codec, coded, codedBytes, r);
    return r;
  }

  /// The build's own encoder for codec `id` (trained codecs decode only with
  /// it), or null.
  const codec::Codec* encoderFor(std::uint8_t id) const {
    for (const BrickEncoder& e : encoders_)
      if (e.id == id) return e.codec;
    return nullptr;
  }

  /// Shape of a payload: the stored brick, or its interior (payloadApron_ 0).
  codec::BrickShape payloadShape() const {
    const std::uint32_t n = layout_.brickSize() + 2 * payloadApron_;
    return {codec::VoxelType(typeOf()), n, n, n};
  }

  // Level 0 of a lossy codec: error of the decoded interior against the input
  // (`shape` is payloadShape()).
  void measureCodecError(const BrickKey& key, const codec::Codec& codec,
                         const codec::BrickShape& shape, std::span<const std::byte> original,
                         BrickResult& r) const {
    std::vector<std::byte> decoded(shape.byteSize());
    if (auto ec = codec.decode(shape, r.payload, decoded))
      throw Error(Errc::kDecodeFailed, fmt::format("codec {} cannot decode its own brick {}: {}",
                                                   codec.id(), key.toString(), ec.message()));
    const std::uint32_t n = shape.nx, A = payloadApron_;
    const VoxelBox box = layout_.interiorBox(key);
    const T* a = reinterpret_cast<const T*>(original.data());
    const T* b = reinterpret_cast<const T*>(decoded.data());
    double maxAbs = 0, sumSq = 0;
    std::uint64_t count = 0;
    for (std::uint64_t z = box.lo[2]; z < box.hi[2]; ++z)
      for (std::uint64_t y = box.lo[1]; y < box.hi[1]; ++y)
        for (std::uint64_t x = box.lo[0]; x < box.hi[0]; ++x) {
          const std::size_t i =
              ((z - box.lo[2] + A) * n + (y - box.lo[1] + A)) * n + (x - box.lo[0] + A);
          if (!isFiniteValue(a[i]) || !isFiniteValue(b[i])) continue;
          const double e = std::abs(double(a[i]) - double(b[i]));
          maxAbs = std::max(maxAbs, e);
          sumSq += e * e;
          ++count;
        }
    r.info.maxError = float(maxAbs);
    r.info.rmsError = count ? float(std::sqrt(sumSq / double(count))) : 0.f;
  }

  static constexpr codec::VoxelType typeOf() {
    if constexpr (std::is_same_v<T, std::uint8_t>) return codec::VoxelType::kU8;
    if constexpr (std::is_same_v<T, std::uint16_t>) return codec::VoxelType::kU16;
    if constexpr (std::is_same_v<T, std::int16_t>) return codec::VoxelType::kI16;
    return codec::VoxelType::kF32;
  }

  VolumeSource& source_;
  const OctreeLayout& layout_;
  std::vector<BrickEncoder> encoders_;
  /// Apron voxels a payload holds: A, or 0 when readers rebuild the apron.
  std::uint32_t payloadApron_;
  T background_;
  detail::StoreWriter& writer_;
  WorkerPool& pool_;
  bool foldErrors_;
  BufferPool buffers_;  // before stages_: it outlives their slices
  std::vector<Stage> stages_;
  std::vector<LevelInfo> levelErrors_;
  std::vector<ErrorRow> errorRows_;  // per level, when the errors are folded in
  static constexpr std::size_t kRowsPerTask = 8;
  double min_ = std::numeric_limits<double>::infinity();
  double max_ = -std::numeric_limits<double>::infinity();
  std::uint64_t finiteCount_ = 0, nanCount_ = 0, infCount_ = 0;
  double level0SumSq_ = 0;  // sum of squared level-0 codec errors
};

template <typename T>
void Builder<T>::measureErrors(std::uint64_t slabSlices,
                               const std::function<void(std::uint64_t)>& progress,
                               const std::atomic<bool>* cancel,
                               const codec::CodecRegistry& codecs) {
  const int levels = layout_.levelCount();
  if (levels <= 1) return;
  // A decoded payload: its interior starts A voxels in along each axis.
  const std::uint32_t B = layout_.brickSize(), A = payloadApron_;
  const codec::BrickShape shape = payloadShape();
  const std::uint32_t n = shape.nx;
  const std::shared_ptr<const ByteSource> temp = writer_.fileSystem().openRead(writer_.tempPath());
  std::vector<BrickInfo>& entries = writer_.entries();

  // Per level >= 1: the decoded interiors of the current brick row, laid out as
  // B slices of the level, and running error sums for that row's bricks.
  // The comparison runs in kBands bands of level-0 rows in parallel. Each band
  // sums into its own arrays, merged in band order when the row is flushed, so
  // the result does not depend on the number of threads or their timing.
  constexpr std::size_t kBands = 8;
  struct ErrorSums {
    std::vector<double> maxAbs, sumSq;
    std::vector<std::uint64_t> count;
  };
  struct RowState {
    std::int64_t row = -1;
    std::vector<T> voxels;  // B * dims.y * dims.x
    std::array<ErrorSums, kBands> bands;
    double levelSumSq = 0;
    std::uint64_t levelCount = 0;
  };
  std::vector<RowState> rows(static_cast<std::size_t>(levels));
  std::vector<std::byte> payload, decoded(shape.byteSize());

  auto flushRow = [&](int L) {
    RowState& rs = rows[std::size_t(L)];
    if (rs.row < 0) return;
    const auto& nb = layout_.bricksPerAxis(L);
    for (std::size_t b = 0; b < std::size_t(nb[0]) * nb[1]; ++b) {
      double maxAbs = 0, sumSq = 0;
      std::uint64_t count = 0;
      for (const ErrorSums& band : rs.bands) {
        maxAbs = std::max(maxAbs, band.maxAbs[b]);
        sumSq += band.sumSq[b];
        count += band.count[b];
      }
      BrickInfo& info =
          entries[layout_.linearIndex({std::uint32_t(L), std::uint32_t(b % nb[0]),
                                       std::uint32_t(b / nb[0]), std::uint32_t(rs.row)})];
      info.maxError = float(maxAbs);
      info.rmsError = count ? float(std::sqrt(sumSq / double(count))) : 0.f;
      LevelInfo& le = levelErrors_[std::size_t(L)];
      le.maxError = std::max(le.maxError, info.maxError);
      rs.levelSumSq += sumSq;
      rs.levelCount += count;
    }
  };

  auto loadRow = [&](int L, std::uint32_t k) {
    flushRow(L);
    RowState& rs = rows[std::size_t(L)];
    const Dims& d = layout_.levelDims(L);
    const auto& nb = layout_.bricksPerAxis(L);
    rs.row = k;
    rs.voxels.assign(std::size_t(B) * d.y * d.x, T{});
    for (ErrorSums& band : rs.bands) {
      band.maxAbs.assign(std::size_t(nb[0]) * nb[1], 0.0);
      band.sumSq.assign(band.maxAbs.size(), 0.0);
      band.count.assign(band.maxAbs.size(), 0);
    }
    for (std::uint32_t j = 0; j < nb[1]; ++j)
      for (std::uint32_t i = 0; i < nb[0]; ++i) {
        const BrickKey key{std::uint32_t(L), i, j, k};
        const BrickInfo& info = entries[layout_.linearIndex(key)];
        if (info.empty()) {
          fillBrick(shape, double(background_), decoded);
        } else {
          payload.resize(info.payloadSize);
          if (const std::error_code ec = readFully(*temp, info.payloadOffset, payload))
            throw Error(Errc::kIo, fmt::format("{}: cannot read brick {} back at byte {}: {}",
                                               writer_.tempPath(), key.toString(),
                                               info.payloadOffset, ec.message()));
          // Bricks of this build's codecs decode with the (possibly trained)
          // encoder itself; a stateful codec's shared decoder has no state.
          const codec::CodecRegistry::Entry* entry = codecs.findNumeric(info.codecId);
          VS_CHECK(entry != nullptr);
          const codec::Codec* own = encoderFor(info.codecId);
          const codec::Codec& dec = own ? *own : *entry->decoder;
          if (auto ec = dec.decode(shape, payload, decoded))
            throw Error(Errc::kDecodeFailed,
                        fmt::format("brick {} does not decode: {}", key.toString(), ec.message()));
        }
        const T* src = reinterpret_cast<const T*>(decoded.data());
        const VoxelBox box = layout_.interiorBox(key);
        for (std::uint64_t z = box.lo[2]; z < box.hi[2]; ++z)
          for (std::uint64_t y = box.lo[1]; y < box.hi[1]; ++y)
            for (std::uint64_t x = box.lo[0]; x < box.hi[0]; ++x)
              rs.voxels[((z - box.lo[2]) * d.y + y) * d.x + x] =
                  src[((z - box.lo[2] + A) * n + (y - box.lo[1] + A)) * n + (x - box.lo[0] + A)];
      }
  };

  const VolumeDesc& desc = source_.desc();
  SlabReader reader(source_, slabSlices);
  for (std::uint64_t z0 = 0; z0 < desc.dims.z; z0 += slabSlices) {
    if (cancel && cancel->load()) throw Error(Errc::kCancelled, "build cancelled");
    const std::span<const std::byte> slab = reader.next(z0);
    const std::uint64_t count = slab.size() / desc.sliceBytes();
    for (std::uint64_t s = 0; s < count; ++s) {
      const std::uint64_t z = z0 + s;
      const T* v0 = reinterpret_cast<const T*>(slab.data() + s * desc.sliceBytes());
      for (int L = 1; L < levels; ++L) {  // decode a level's row as z enters it
        const std::uint32_t k = std::uint32_t((z >> L) / B);
        if (rows[std::size_t(L)].row != std::int64_t(k)) loadRow(L, k);
      }
      pool_.parallelFor(kBands, [&](std::size_t band) {
        const std::uint64_t yBegin = desc.dims.y * band / kBands;
        const std::uint64_t yEnd = desc.dims.y * (band + 1) / kBands;
        for (int L = 1; L < levels; ++L) {
          RowState& rs = rows[std::size_t(L)];
          ErrorSums& acc = rs.bands[band];
          const std::uint64_t zL = z >> L;
          const Dims& d = layout_.levelDims(L);
          const std::uint32_t nbx = layout_.bricksPerAxis(L)[0];
          const T* plane = rs.voxels.data() + (zL - std::uint64_t(rs.row) * B) * d.y * d.x;
          const std::uint64_t span = std::uint64_t(B) << L;  // level-0 x per brick
          for (std::uint64_t y = yBegin; y < yEnd; ++y) {
            const std::uint64_t yL = y >> L;
            const T* dl = plane + yL * d.x;
            const T* src = v0 + y * desc.dims.x;
            const std::size_t rowBrick = std::size_t(yL / B) * nbx;
            // One brick's stretch of the row at a time, summed in registers.
            for (std::uint32_t bx = 0; bx < nbx; ++bx) {
              const std::uint64_t xBegin = bx * span, xEnd = std::min(desc.dims.x, xBegin + span);
              const std::size_t bi = rowBrick + bx;
              if constexpr (std::is_floating_point_v<T>) {
                double maxAbs = 0, sumSq = 0;
                std::uint64_t count = 0;
                for (std::uint64_t x = xBegin; x < xEnd; ++x) {
                  const T a = src[x], b = dl[x >> L];
                  if (!isFiniteValue(a) || !isFiniteValue(b)) continue;
                  const double e = std::abs(double(a) - double(b));
                  maxAbs = std::max(maxAbs, e);
                  sumSq += e * e;
                  ++count;
                }
                acc.maxAbs[bi] = std::max(acc.maxAbs[bi], maxAbs);
                acc.sumSq[bi] += sumSq;
                acc.count[bi] += count;
              } else {
                // Integer voxels: |a - b| <= 65535, so a stretch of at most
                // 2^20 squares sums exactly in 64 bits (and in a double).
                std::int64_t maxAbs = 0;
                std::uint64_t sumSq = 0;
                for (std::uint64_t x = xBegin; x < xEnd; ++x) {
                  const std::int64_t e = std::int64_t(src[x]) - std::int64_t(dl[x >> L]);
                  const std::int64_t m = e < 0 ? -e : e;
                  maxAbs = std::max(maxAbs, m);
                  sumSq += std::uint64_t(m * m);
                }
                acc.maxAbs[bi] = std::max(acc.maxAbs[bi], double(maxAbs));
                acc.sumSq[bi] += double(sumSq);
                acc.count[bi] += xEnd - xBegin;
              }
            }
          }
        }
      });
    }
    if (progress) progress((z0 + count) * desc.sliceVoxels());
  }
  for (int L = 1; L < levels; ++L) {
    flushRow(L);
    const RowState& rs = rows[std::size_t(L)];
    levelErrors_[std::size_t(L)].rmsError =
        rs.levelCount ? float(std::sqrt(rs.levelSumSq / double(rs.levelCount))) : 0.f;
  }
}

/// SplitMix64 (Steele et al. 2014): a tiny generator whose sequence is fixed by
/// its definition, unlike std::uniform_int_distribution's.
struct SplitMix64 {
  std::uint64_t state;
  std::uint64_t next() {
    std::uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
};

/// Where the training pass cuts its blocks: cubes of `edge`^3 voxels whose
/// origins are `stride` apart, the first at -`offset` (the store's bricks:
/// edge B + 2A, stride B, offset A; plain blocks: stride = edge, offset 0).
/// Coordinates outside the volume are clamped, as the builder fills aprons.
struct BlockGrid {
  std::uint32_t edge = 0, stride = 0, offset = 0;
};

/// What the training pass gathered: the sampled blocks, each one's interior
/// extent inside the volume (its `stride`^3 cell clipped to the volume), how
/// many non-background blocks it drew from, and the finite value range of
/// every voxel it read (the whole level 0).
struct TrainingBlocks {
  std::vector<std::byte> voxels;
  std::vector<std::array<std::uint32_t, 3>> interiors;
  std::uint64_t candidates = 0;
  double valueMin = 0, valueMax = -1;  // max < min: no finite voxel
};

/// The training pass: a uniform sample of at most `maxBlocks` blocks of
/// `grid`, drawn by reservoir sampling (Vitter's algorithm R, fixed seed) in
/// streaming order, so memory is the sample plus one block's slices whatever
/// the volume's size. Blocks whose voxels all equal the background are
/// skipped: they become empty bricks and teach nothing.
template <typename T>
TrainingBlocks sampleTrainingBlocks(VolumeSource& source, const BlockGrid& grid,
                                    std::size_t maxBlocks, T background,
                                    const std::function<void(std::uint64_t)>& progress,
                                    const std::atomic<bool>* cancel) {
  const VolumeDesc& desc = source.desc();
  const Dims& d = desc.dims;
  const std::uint32_t edge = grid.edge;
  const std::size_t blockVoxels = std::size_t(edge) * edge * edge;
  std::vector<T> sample;
  sample.reserve(std::min<std::uint64_t>(maxBlocks, 1u << 16) * blockVoxels);
  TrainingBlocks out;
  std::vector<T> slab(std::size_t(edge) * desc.sliceVoxels()), block(blockVoxels);
  SplitMix64 rng{0x5657534256514231ull};  // fixed seed: the build is deterministic
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  auto clampTo = [](std::int64_t v, std::uint64_t size) {
    return std::uint64_t(std::clamp<std::int64_t>(v, 0, std::int64_t(size) - 1));
  };
  const std::int64_t offset = grid.offset;
  for (std::uint64_t z0 = 0; z0 < d.z; z0 += grid.stride) {
    if (cancel && cancel->load()) throw Error(Errc::kCancelled, "build cancelled");
    const std::int64_t zStart = std::int64_t(z0) - offset;
    const std::uint64_t first = clampTo(zStart, d.z);
    const std::uint64_t count = clampTo(zStart + edge - 1, d.z) - first + 1;
    const std::span<T> slices(slab.data(), count * desc.sliceVoxels());
    source.readSlab(first, count, std::as_writable_bytes(slices));
    for (const T v : slices)
      if (isFiniteValue(v)) {
        lo = std::min(lo, double(v));
        hi = std::max(hi, double(v));
      }
    for (std::uint64_t y0 = 0; y0 < d.y; y0 += grid.stride)
      for (std::uint64_t x0 = 0; x0 < d.x; x0 += grid.stride) {
        bool allBackground = true;
        for (std::size_t v = 0; v < blockVoxels; ++v) {
          const std::uint64_t x = clampTo(std::int64_t(x0) - offset + std::int64_t(v % edge), d.x);
          const std::uint64_t y =
              clampTo(std::int64_t(y0) - offset + std::int64_t((v / edge) % edge), d.y);
          const std::uint64_t z =
              clampTo(zStart + std::int64_t(v / (std::size_t(edge) * edge)), d.z) - first;
          block[v] = slab[(z * d.y + y) * d.x + x];
          allBackground &= std::memcmp(&block[v], &background, sizeof(T)) == 0;
        }
        if (allBackground) continue;
        const std::array<std::uint32_t, 3> interior{
            std::uint32_t(std::min<std::uint64_t>(grid.stride, d.x - x0)),
            std::uint32_t(std::min<std::uint64_t>(grid.stride, d.y - y0)),
            std::uint32_t(std::min<std::uint64_t>(grid.stride, d.z - z0))};
        ++out.candidates;
        if (sample.size() < maxBlocks * blockVoxels) {
          sample.insert(sample.end(), block.begin(), block.end());
          out.interiors.push_back(interior);
        } else {
          const std::uint64_t j = rng.next() % out.candidates;
          if (j < maxBlocks) {
            std::copy(block.begin(), block.end(), sample.begin() + std::ptrdiff_t(j * blockVoxels));
            out.interiors[j] = interior;
          }
        }
      }
    if (progress) progress(std::min<std::uint64_t>(z0 + grid.stride, d.z) * desc.sliceVoxels());
  }
  out.voxels.resize(sample.size() * sizeof(T));
  std::memcpy(out.voxels.data(), sample.data(), out.voxels.size());
  if (hi >= lo) {
    out.valueMin = lo;
    out.valueMax = hi;
  }
  return out;
}

/// A codec of the build with its registry entry.
struct Encoder {
  const codec::CodecRegistry::Entry* entry = nullptr;
  std::unique_ptr<codec::Codec> codec;
};

/// The build's codecs: options.codec with its parameters, or for kAutoCodec
/// wavelet (max_error = E), zfp (tolerance = E) and zstd (lossless), each
/// brick keeping the smallest payload, so every voxel is within E.
std::vector<Encoder> makeEncoders(const BuildOptions& options, const codec::CodecRegistry& codecs) {
  std::vector<Encoder> out;
  if (options.codec != kAutoCodec) {
    out.push_back({codecs.find(options.codec), codecs.create(options.codec, options.codecParams)});
    return out;
  }
  const auto bound = options.codecParams.find("max_error");
  if (bound == options.codecParams.end() || options.codecParams.size() != 1)
    throw Error(Errc::kInvalidArgument,
                "codec auto takes exactly one parameter, max_error (--max-error E): the bound "
                "every brick's codec must meet");
  const std::pair<const char*, codec::CodecParams> choices[] = {
      {"wavelet", {{"max_error", bound->second}}},
      {"zfp", {{"tolerance", bound->second}}},
      {"zstd", {}}};
  for (const auto& [id, params] : choices)
    if (const codec::CodecRegistry::Entry* entry = codecs.find(id))
      out.push_back({entry, codecs.create(id, params)});
  if (out.empty())
    throw Error(Errc::kInvalidArgument, "codec auto: none of wavelet, zfp, zstd is registered");
  return out;
}

}  // namespace

ApronCoding defaultApronCoding(std::string_view codec) {
  return codec == "wavelet" || codec == "zfp" || codec == kAutoCodec ? ApronCoding::kRebuilt
                                                                     : ApronCoding::kStored;
}

BuildSummary buildStore(VolumeSource& source, const std::string& outPath,
                        const BuildOptions& options, const codec::CodecRegistry& codecs,
                        const std::function<void(const BuildProgress&)>& progress,
                        const std::atomic<bool>* cancel) {
  const auto start = Clock::now();
  const VolumeDesc& desc = source.desc();
  const OctreeLayout layout(desc.dims, options.brickSize, options.apron);
  if (options.storeVersion < 1 || options.storeVersion > kStoreVersion)
    throw Error(Errc::kInvalidArgument, fmt::format("store version {} cannot be written (1..{})",
                                                    options.storeVersion, kStoreVersion));
  // With no apron there is nothing to rebuild: such a store codes its bricks
  // whole; versions 1 and 2 cannot say an apron is rebuilt, so unless told
  // otherwise they store it.
  const ApronCoding apronCoding =
      layout.apron() == 0 ? ApronCoding::kStored
                          : options.apronCoding.value_or(options.storeVersion < 3
                                                             ? ApronCoding::kStored
                                                             : defaultApronCoding(options.codec));
  if (apronCoding == ApronCoding::kRebuilt && options.storeVersion < 3)
    throw Error(Errc::kInvalidArgument,
                fmt::format("store version {} cannot rebuild aprons (version 3 can): use "
                            "--apron-coding stored with it",
                            options.storeVersion));
  const bool rebuilt = apronCoding == ApronCoding::kRebuilt;
  std::vector<Encoder> encoders = makeEncoders(options, codecs);
  const std::uint64_t total = desc.dims.voxelCount();

  // Memory plan: each level keeps B + 2A window slices, one pending slice and one
  // in flight; levels shrink 4x per step, so their sum is below 4/3 of level 0.
  // Workers hold a row of results (about the window again) and a brick each.
  const std::uint64_t sliceBytes = desc.sliceBytes();
  std::uint64_t levelBytes = 0;
  for (int L = 0; L < layout.levelCount(); ++L) {
    const Dims& d = layout.levelDims(L);
    levelBytes +=
        (std::uint64_t(layout.storedEdge()) + 2) * d.x * d.y * codec::bytesPerVoxel(desc.type);
  }
  const int threads = options.threads > 0 ? options.threads
                                          : int(std::max(1u, std::thread::hardware_concurrency()));
  // One pool for the whole build: training, the build pass and the error pass.
  WorkerPool pool(threads);
  const std::uint64_t rowBytes = std::uint64_t(layout.bricksPerAxis(0)[0]) *
                                 layout.bricksPerAxis(0)[1] * layout.storedVoxels() *
                                 codec::bytesPerVoxel(desc.type);
  // Whether the build pass measures the errors itself (Builder::canFoldErrors);
  // a codec's losslessness does not change with training.
  bool foldErrors = false;
  std::uint64_t footprintBytes = 0;
  if (options.measureErrors && layout.levelCount() > 1)
    codec::visitVoxelType(desc.type, [&]<typename T>() {
      std::vector<BrickEncoder> plain;
      for (const Encoder& e : encoders) plain.push_back({e.codec.get(), e.entry->numericId});
      foldErrors = Builder<T>::canFoldErrors(layout, plain);
      if (foldErrors) footprintBytes = Builder<T>::footprintBytes(layout);
    });
  const std::uint64_t fixedBytes = levelBytes + footprintBytes + rowBytes +
                                   std::uint64_t(threads) * 3 * layout.storedVoxels() * 4 +
                                   layout.totalBricks() * sizeof(BrickInfo);
  // Two slabs: the one being processed and the next, read meanwhile.
  if (fixedBytes + 2 * sliceBytes > options.memoryLimitBytes)
    throw Error(Errc::kInvalidArgument,
                fmt::format("--memory-limit {} MB is too small for {} slices of {} with brick {}: "
                            "the pipeline needs at least {} MB",
                            options.memoryLimitBytes >> 20, desc.dims.toString(),
                            codec::toString(desc.type), layout.brickSize(),
                            ((fixedBytes + 2 * sliceBytes) >> 20) + 1));
  // The two slabs of the read-ahead together take what one slab of up to 64
  // slices took before it.
  const std::uint64_t slabSlices = std::clamp<std::uint64_t>(
      (options.memoryLimitBytes - fixedBytes) / 8 / std::max<std::uint64_t>(sliceBytes, 1), 1,
      std::min<std::uint64_t>(32, desc.dims.z));

  // Pass 1: the background.
  double background = 0;
  if (options.background) {
    background = *options.background;
  } else if (desc.background) {
    background = *desc.background;
  } else {
    const VolumeStats stats =
        computeVolumeStats(source, slabSlices * sliceBytes, [&](std::uint64_t done, std::uint64_t) {
          if (progress) progress({"scan", std::min(done, total), total});
          if (cancel && cancel->load()) throw Error(Errc::kCancelled, "build cancelled");
        });
    background = stats.min;
  }

  // Pass 1b: training. The codebooks (vq) or the quantiser step (wavelet psnr)
  // are per volume: learnt from level 0 and used for every level (FORMAT.md
  // "Codec state"; a codec with no state to keep stores none).
  std::vector<format::CodecStateRecord> codecStates;
  for (Encoder& encoder : encoders) {
    const std::optional<codec::TrainingRequest> request = encoder.codec->trainingRequest();
    if (!request) continue;
    // A codec trained on the store's bricks sees what it will code: the
    // stored bricks, or their interiors when the aprons are rebuilt.
    const BlockGrid grid =
        !request->storeBricks ? BlockGrid{request->blockEdge, request->blockEdge, 0}
        : rebuilt             ? BlockGrid{layout.brickSize(), layout.brickSize(), 0}
                              : BlockGrid{layout.storedEdge(), layout.brickSize(), layout.apron()};
    // The sample and the trainer's working copy (about 4 bytes per voxel plus
    // 32 per block) stay within half the memory budget.
    const std::uint64_t perBlock =
        std::uint64_t(grid.edge) * grid.edge * grid.edge * (codec::bytesPerVoxel(desc.type) + 4) +
        32;
    const std::size_t maxBlocks = std::size_t(
        std::clamp<std::uint64_t>(options.memoryLimitBytes / 2 / perBlock, 1, request->maxBlocks));
    TrainingBlocks blocks;
    codec::visitVoxelType(desc.type, [&]<typename T>() {
      blocks = sampleTrainingBlocks<T>(
          source, grid, maxBlocks, fromDouble<T>(background),
          [&](std::uint64_t done) {
            if (progress) progress({"train", done, total});
          },
          cancel);
    });
    codec::TrainingSample sample{.type = desc.type,
                                 .blockEdge = grid.edge,
                                 .voxels = blocks.voxels,
                                 .pool = &pool,
                                 .volumeVoxels = total,
                                 .volumeBlocks = blocks.candidates,
                                 .valueMin = blocks.valueMin,
                                 .valueMax = blocks.valueMax};
    if (request->storeBricks) {
      sample.apron = grid.offset;
      sample.interiors = blocks.interiors;
    }
    encoder.codec = encoder.codec->trained(sample);
    if (std::vector<std::byte> state = encoder.codec->state(); !state.empty())
      codecStates.push_back({encoder.entry->numericId, std::move(state)});
  }

  detail::StoreWriter writer(outPath, layout,
                             options.fileSystem ? *options.fileSystem : localFileSystem());
  BuildSummary summary;
  StoreHeader header;
  header.version = options.storeVersion;
  header.dims = desc.dims;
  header.type = desc.type;
  header.brickSize = layout.brickSize();
  header.apron = layout.apron();
  header.apronCoding = apronCoding;
  header.levelCount = std::uint32_t(layout.levelCount());
  header.spacing = desc.spacing;
  header.background = background;

  codec::visitVoxelType(desc.type, [&]<typename T>() {
    std::vector<BrickEncoder> brickEncoders;
    for (const Encoder& e : encoders) brickEncoders.push_back({e.codec.get(), e.entry->numericId});
    Builder<T> b(source, layout, std::move(brickEncoders), background, writer, pool, foldErrors,
                 apronCoding);
    b.build(
        slabSlices,
        [&](std::uint64_t done) {
          if (progress) progress({"build", done, total});
        },
        cancel);
    if (foldErrors) {
      // Measured by the build pass.
    } else if (options.measureErrors) {
      b.measureErrors(
          slabSlices,
          [&](std::uint64_t done) {
            if (progress) progress({"errors", done, total});
          },
          cancel, codecs);
    } else {
      b.markErrorsUnmeasured();
    }
    header.valueMin = b.valueMin();
    header.valueMax = b.valueMax();
    summary.valueMin = header.valueMin;
    summary.valueMax = header.valueMax;
    summary.level0MaxError = b.levelErrors().front().maxError;
    summary.level0RmsError = b.levelErrors().front().rmsError;
    header.nanCount = b.nanCount();
    header.infCount = b.infCount();
    // For integer types the background must be a representable value.
    header.background = double(fromDouble<T>(background));

    nlohmann::json meta;
    meta["builder"] = "volstream 0.1";
    meta["source"] = options.metadataSource.empty() ? desc.source : options.metadataSource;
    meta["source_format"] = desc.format;
    meta["codec"] = options.codec;
    meta["codec_params"] = options.codecParams;
    meta["apron_coding"] = rebuilt ? "rebuilt" : "stored";
    meta["errors_measured"] = options.measureErrors;
    writer.finish(header, b.levelErrors(), meta.dump(), codecStates);
  });

  summary.inputBytes = desc.totalBytes();
  summary.fileBytes = writer.fileBytes();
  // Summed from the index: after finish() the file also holds the sections.
  for (const BrickInfo& e : writer.entries()) summary.payloadBytes += e.payloadSize;
  summary.bricksTotal = layout.totalBricks();
  for (const BrickInfo& e : writer.entries())
    (e.empty() ? summary.bricksEmpty : summary.bricksStored)++;
  summary.levels = layout.levelCount();
  summary.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  summary.pipelineBytes = fixedBytes + 2 * slabSlices * sliceBytes;
  summary.background = header.background;
  return summary;
}

}  // namespace volstream::brickstore
