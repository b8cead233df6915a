// The "vq" codec (numeric id 4): hierarchical vector quantisation after
// Schneider & Westermann 2003 (course notes ch. 48.3, fig. 48.8). Lossy.
//
// The brick is cut into 4x4x4 blocks (blocks at a brick edge that is not a
// multiple of 4 are padded by clamping the voxel coordinates to the brick, so
// the padding repeats the edge voxels; the decoder writes only voxels inside
// the brick). Each block is split into three frequency bands:
//   - its mean m (quantised per brick to 8 bits for u8 bricks, 16 bits else),
//   - an 8-vector: the means of its 2x2x2 octants minus m,
//   - a 64-vector: the voxels minus m minus the (quantised) octant vector.
// The 8-vectors and 64-vectors are replaced by indices into two codebooks that
// are trained once per volume (LBG / k-means from a PCA-split start) and kept
// in the store's codec-state section, so decoding a voxel is two lookups and
// two adds. Payload, state and decoder checks: brickstore/FORMAT.md, "vq (id 4)".
//
// | parameter | values          | default | meaning                                  |
// |-----------|-----------------|---------|------------------------------------------|
// | codebook  | 256, 1024, 4096 | 256     | entries per codebook (16-bit indices > 256) |
// | zstd      | 0, 1            | 1       | zstd over the index arrays when it is smaller |
// | iterations | 1 .. 100       | 6       | LBG iterations per codebook (fewer on convergence) |
//
// NaN and +-Inf voxels (f32) are stored exactly in a run list beside the
// blocks; inside a block they are replaced by the mean of its finite voxels
// before quantisation. Decoded values are clamped to the brick's finite range.
#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <new>
#include <stdexcept>

#include <volstream/codec/check.h>
#include <volstream/codec/codec.h>
#include <volstream/codec/errc.h>
#include <volstream/codec/vq.h>
#include <volstream/codec/worker_pool.h>

#include "params.h"
#include "zstd_frame.h"

namespace volstream::codec::detail {
namespace {

static_assert(std::endian::native == std::endian::little,
              "vq payloads and states are little-endian; a big-endian host needs byte swaps here");

constexpr std::uint32_t kBlockEdge = 4;
constexpr std::size_t kBlockVoxels = 64;
constexpr std::size_t kOctants = 8;
constexpr std::size_t kHeaderSize = 32;
constexpr std::uint32_t kMaxExtent = 65535;  // extents are stored as u16
constexpr std::size_t kRunSize = 12;
constexpr std::size_t kStateHeaderSize = 16;
constexpr std::array<std::uint8_t, 4> kStateMagic{'V', 'Q', 'C', 'B'};
constexpr std::uint8_t kStateVersion = 1;
constexpr std::uint32_t kNarrowIndexLimit = 256;  // codebooks up to this size use 8-bit indices
constexpr std::uint32_t kCodebookSizes[] = {256, 1024, 4096};
constexpr std::size_t kMaxTrainingBlocks = 65536;
// LBG iterations by default. On ch2better (codebook 4096, 2 threads) 6
// instead of 20 halve the training time (14 -> 7 s) for +0.005 RMS error at
// level 0 (2.990 -> 2.995); scripts/vq-bench prints the rows for three volumes.
constexpr int kDefaultLbgIterations = 6;
constexpr double kLbgConvergence = 1e-4;  // stop when distortion improves by less (relative)
constexpr int kPowerIterations = 8;
constexpr std::size_t kAssignChunk = 2048;  // vectors per parallel work item
constexpr int kZstdLevel = 3;

constexpr std::uint8_t kFlagZstd = 0x01;
constexpr std::uint8_t kFlagWideMeans = 0x02;
constexpr std::uint8_t kFlagWideIndex8 = 0x04;
constexpr std::uint8_t kFlagWideIndex64 = 0x08;
constexpr std::uint8_t kKnownFlags = 0x0F;

/// Octant (0..7, x fastest) of voxel v = (z*4 + y)*4 + x of a block.
constexpr std::array<std::uint8_t, kBlockVoxels> kOctantOf = [] {
  std::array<std::uint8_t, kBlockVoxels> o{};
  for (std::size_t v = 0; v < kBlockVoxels; ++v) {
    const std::size_t x = v % 4, y = (v / 4) % 4, z = v / 16;
    o[v] = std::uint8_t((z / 2) * 4 + (y / 2) * 2 + x / 2);
  }
  return o;
}();

std::size_t pad4(std::size_t n) {
  return (n + 3) & ~std::size_t(3);
}

template <typename T>
void put(std::byte* out, T v) {
  std::memcpy(out, &v, sizeof(T));
}
template <typename T>
T get(const std::byte* in) {
  T v;
  std::memcpy(&v, in, sizeof(T));
  return v;
}

float toFloatClamped(double v) {
  constexpr double kMax = std::numeric_limits<float>::max();
  return float(std::clamp(v, -kMax, kMax));
}

// ---------------------------------------------------------------------------
// Nearest codeword. The result is the full search's: the entry with the least
// squared distance summed in f32 in chunks of 8 (the order fixes the value),
// ties to the lowest index. Entries are visited in order of their norm's
// distance from the query's, outward from it: (|v| - |e|)^2 <= |v - e|^2
// bounds every entry not yet visited, so the search stops once that bound
// exceeds the best distance. The bound is taken with a relative margin of
// 1e-4, far above the f32 rounding of a 64-term sum (< 5e-6), so no entry the
// full search could choose is skipped. A candidate is dropped as soon as its
// running distance exceeds the best one (partial-distance elimination).
template <std::size_t Dim>
class CodebookSearch {
 public:
  CodebookSearch() = default;
  /// `book` (size entries of Dim floats) must outlive the search.
  CodebookSearch(const float* book, std::uint32_t size) : book_(book), size_(size) {
    norm_.resize(size);
    order_.resize(size);
    std::vector<double> norms(size);
    for (std::uint32_t k = 0; k < size; ++k) {
      double n2 = 0;
      for (std::size_t c = 0; c < Dim; ++c) n2 += double(book[k * Dim + c]) * book[k * Dim + c];
      norms[k] = std::sqrt(n2);
      order_[k] = k;
    }
    std::sort(order_.begin(), order_.end(), [&](std::uint32_t a, std::uint32_t b) {
      return norms[a] < norms[b] || (norms[a] == norms[b] && a < b);
    });
    for (std::uint32_t i = 0; i < size; ++i) norm_[i] = norms[order_[i]];
  }

  std::uint32_t nearest(const float* v, float* distance) const {
    double n2 = 0;
    for (std::size_t c = 0; c < Dim; ++c) n2 += double(v[c]) * v[c];
    const double nv = std::sqrt(n2);
    std::size_t hi = std::size_t(std::lower_bound(norm_.begin(), norm_.end(), nv) - norm_.begin());
    std::size_t lo = hi;  // entries [lo, hi) visited; next below is lo - 1
    // Until an entry is visited: "entry 0 at infinite distance", which every
    // finite distance beats and which is the answer when all distances are.
    float best = std::numeric_limits<float>::infinity();
    std::uint32_t bestIndex = 0;
    while (lo > 0 || hi < size_) {
      const double gapLo = lo > 0 ? nv - norm_[lo - 1] : std::numeric_limits<double>::infinity();
      const double gapHi = hi < size_ ? norm_[hi] - nv : std::numeric_limits<double>::infinity();
      const bool takeLo = gapLo <= gapHi;
      const double gap = takeLo ? gapLo : gapHi;
      if (gap * gap > double(best) * (1 + 1e-4)) break;  // the other side is farther
      const std::uint32_t k = order_[takeLo ? --lo : hi++];
      const float* e = book_ + std::size_t(k) * Dim;
      float d = 0;
      for (std::size_t c0 = 0; c0 < Dim && d <= best; c0 += 8)
        for (std::size_t c = c0; c < c0 + 8; ++c) d += (v[c] - e[c]) * (v[c] - e[c]);
      if (d < best || (d == best && k < bestIndex)) {
        best = d;
        bestIndex = k;
      }
    }
    if (distance) *distance = best;
    return bestIndex;
  }

 private:
  const float* book_ = nullptr;
  std::uint32_t size_ = 0;
  std::vector<double> norm_;          // ascending
  std::vector<std::uint32_t> order_;  // entry index of each norm_
};

/// The trained state: two codebooks, entry-major; entry 0 of each is the zero
/// vector (fixed, never trained), so constant blocks are reproduced exactly.
/// Each search is built once its codebook is final (index(): both).
struct Codebooks {
  std::uint32_t size8 = 0, size64 = 0;
  std::vector<float> cb8;   // size8 * 8
  std::vector<float> cb64;  // size64 * 64
  CodebookSearch<kOctants> search8;
  CodebookSearch<kBlockVoxels> search64;

  Codebooks() = default;
  Codebooks(const Codebooks&) = delete;  // the searches point into the vectors
  Codebooks& operator=(const Codebooks&) = delete;
  void index() {
    search8 = CodebookSearch<kOctants>(cb8.data(), size8);
    search64 = CodebookSearch<kBlockVoxels>(cb64.data(), size64);
  }
};

// ---------------------------------------------------------------------------
// Training (course notes ch. 48.3: "a modified LBG-Algorithm based on an
// initial codebook generated by principal component analysis").

/// One cell of the PCA split: its member vectors, centroid and distortion
/// (sum of squared distances to the centroid).
struct Cell {
  std::vector<std::uint32_t> members;
  std::vector<double> centroid;
  double distortion = 0;
};

template <std::size_t Dim>
void finishCell(const std::vector<float>& vecs, Cell& cell) {
  cell.centroid.assign(Dim, 0.0);
  for (std::uint32_t m : cell.members)
    for (std::size_t c = 0; c < Dim; ++c) cell.centroid[c] += vecs[std::size_t(m) * Dim + c];
  for (double& c : cell.centroid) c /= double(cell.members.size());
  cell.distortion = 0;
  for (std::uint32_t m : cell.members)
    for (std::size_t c = 0; c < Dim; ++c) {
      const double d = vecs[std::size_t(m) * Dim + c] - cell.centroid[c];
      cell.distortion += d * d;
    }
}

/// Splits `cell` by the hyperplane through its centroid normal to its
/// principal axis (power iteration from the direction of its farthest member).
template <std::size_t Dim>
std::pair<Cell, Cell> splitCell(const std::vector<float>& vecs, const Cell& cell) {
  auto deviation = [&](std::uint32_t m, std::size_t c) {
    return vecs[std::size_t(m) * Dim + c] - cell.centroid[c];
  };
  std::array<double, Dim> axis{};
  double farthest = -1;
  for (std::uint32_t m : cell.members) {
    double d = 0;
    for (std::size_t c = 0; c < Dim; ++c) d += deviation(m, c) * deviation(m, c);
    if (d > farthest) {
      farthest = d;
      for (std::size_t c = 0; c < Dim; ++c) axis[c] = deviation(m, c);
    }
  }
  for (int it = 0; it < kPowerIterations; ++it) {
    std::array<double, Dim> next{};
    for (std::uint32_t m : cell.members) {
      double p = 0;
      for (std::size_t c = 0; c < Dim; ++c) p += deviation(m, c) * axis[c];
      for (std::size_t c = 0; c < Dim; ++c) next[c] += deviation(m, c) * p;
    }
    double norm = 0;
    for (double v : next) norm += v * v;
    if (!(norm > 0)) break;
    norm = std::sqrt(norm);
    for (std::size_t c = 0; c < Dim; ++c) axis[c] = next[c] / norm;
  }
  Cell lo, hi;
  for (std::uint32_t m : cell.members) {
    double p = 0;
    for (std::size_t c = 0; c < Dim; ++c) p += deviation(m, c) * axis[c];
    (p > 0 ? hi : lo).members.push_back(m);
  }
  if (lo.members.empty() || hi.members.empty()) {
    // Every projection on one side (a degenerate axis): split off the member
    // farthest from the centroid instead.
    std::uint32_t far = cell.members.front();
    double best = -1;
    for (std::uint32_t m : cell.members) {
      double d = 0;
      for (std::size_t c = 0; c < Dim; ++c) d += deviation(m, c) * deviation(m, c);
      if (d > best) best = d, far = m;
    }
    lo.members.clear();
    hi.members.assign(1, far);
    for (std::uint32_t m : cell.members)
      if (m != far) lo.members.push_back(m);
  }
  finishCell<Dim>(vecs, lo);
  finishCell<Dim>(vecs, hi);
  return {std::move(lo), std::move(hi)};
}

/// Trains a `size`-entry codebook for `vecs` (n vectors of Dim floats). Entry 0
/// stays the zero vector. Deterministic for any pool size.
template <std::size_t Dim>
std::vector<float> trainCodebook(const std::vector<float>& vecs, std::uint32_t size, int iterations,
                                 WorkerPool& pool) {
  const std::size_t n = vecs.size() / Dim;
  std::vector<float> book(std::size_t(size) * Dim, 0.f);
  if (n == 0) return book;

  // PCA-split initialisation: repeatedly split the cell with the largest
  // distortion until there are size - 1 cells (or no cell can be split).
  std::vector<Cell> cells(1);
  cells[0].members.resize(n);
  for (std::size_t i = 0; i < n; ++i) cells[0].members[i] = std::uint32_t(i);
  finishCell<Dim>(vecs, cells[0]);
  while (cells.size() + 1 < size) {
    std::size_t worst = 0;
    for (std::size_t c = 1; c < cells.size(); ++c)
      if (cells[c].distortion > cells[worst].distortion) worst = c;
    if (!(cells[worst].distortion > 0) || cells[worst].members.size() < 2) break;
    auto [lo, hi] = splitCell<Dim>(vecs, cells[worst]);
    cells[worst] = std::move(lo);
    cells.push_back(std::move(hi));
  }
  for (std::size_t c = 0; c < cells.size(); ++c)
    for (std::size_t d = 0; d < Dim; ++d)
      book[(c + 1) * Dim + d] = toFloatClamped(cells[c].centroid[d]);
  cells.clear();

  // LBG (generalised Lloyd) iterations.
  std::vector<std::uint32_t> assign(n);
  std::vector<float> dist(n);
  std::vector<double> sums(std::size_t(size) * Dim);
  std::vector<std::uint64_t> counts(size);
  std::vector<double> cellDistortion(size);
  std::vector<std::uint32_t> farthest(size);
  double previous = std::numeric_limits<double>::infinity();
  for (int it = 0; it < iterations; ++it) {
    const CodebookSearch<Dim> search(book.data(), size);
    pool.parallelChunks(n, kAssignChunk, [&](std::size_t begin, std::size_t end) {
      for (std::size_t i = begin; i < end; ++i)
        assign[i] = search.nearest(&vecs[i * Dim], &dist[i]);
    });
    std::fill(sums.begin(), sums.end(), 0.0);
    std::fill(counts.begin(), counts.end(), 0);
    std::fill(cellDistortion.begin(), cellDistortion.end(), 0.0);
    std::vector<float> farthestDist(size, -1.f);
    double total = 0;
    for (std::size_t i = 0; i < n; ++i) {
      const std::uint32_t k = assign[i];
      ++counts[k];
      for (std::size_t d = 0; d < Dim; ++d) sums[std::size_t(k) * Dim + d] += vecs[i * Dim + d];
      cellDistortion[k] += dist[i];
      total += dist[i];
      if (dist[i] > farthestDist[k]) farthestDist[k] = dist[i], farthest[k] = std::uint32_t(i);
    }
    for (std::uint32_t k = 1; k < size; ++k)
      if (counts[k] > 0)
        for (std::size_t d = 0; d < Dim; ++d)
          book[std::size_t(k) * Dim + d] =
              toFloatClamped(sums[std::size_t(k) * Dim + d] / double(counts[k]));
    // Empty cells: re-seed each with the farthest member of the cell that has
    // the largest remaining distortion, which splits that cell next round.
    for (std::uint32_t k = 1; k < size; ++k) {
      if (counts[k] > 0) continue;
      std::uint32_t worst = 0;
      for (std::uint32_t c = 1; c < size; ++c)
        if (cellDistortion[c] > cellDistortion[worst]) worst = c;
      if (!(cellDistortion[worst] > 0)) break;
      std::copy_n(&vecs[std::size_t(farthest[worst]) * Dim], Dim, &book[std::size_t(k) * Dim]);
      cellDistortion[worst] = 0;
    }
    if (!(total > 0) || previous - total <= kLbgConvergence * total) break;
    previous = total;
  }
  return book;
}

// ---------------------------------------------------------------------------
// Blocks of a brick.

/// The 4^3 block (bx, by, bz) of a brick as doubles, coordinates clamped to the
/// brick. Non-finite voxels are replaced by the mean of the block's finite ones
/// (0 if it has none). Returns the block mean.
template <typename T>
double loadBlock(const T* voxels, const BrickShape& s, std::uint32_t bx, std::uint32_t by,
                 std::uint32_t bz, double* x) {
  double sum = 0;
  int finite = 0;
  bool anyNonFinite = false;
  for (std::size_t v = 0; v < kBlockVoxels; ++v) {
    const std::uint32_t px = std::min(bx * 4 + std::uint32_t(v % 4), s.nx - 1);
    const std::uint32_t py = std::min(by * 4 + std::uint32_t((v / 4) % 4), s.ny - 1);
    const std::uint32_t pz = std::min(bz * 4 + std::uint32_t(v / 16), s.nz - 1);
    const T t = voxels[(std::size_t(pz) * s.ny + py) * s.nx + px];
    x[v] = double(t);
    if (std::isfinite(x[v])) {
      sum += x[v];
      ++finite;
    } else {
      anyNonFinite = true;
    }
  }
  const double mean = finite ? sum / finite : 0.0;
  if (anyNonFinite)
    for (std::size_t v = 0; v < kBlockVoxels; ++v)
      if (!std::isfinite(x[v])) x[v] = mean;
  return mean;
}

/// Octant means of `x` minus `mean`.
void octantVector(const double* x, double mean, float* d8) {
  std::array<double, kOctants> sum{};
  for (std::size_t v = 0; v < kBlockVoxels; ++v) sum[kOctantOf[v]] += x[v];
  for (std::size_t o = 0; o < kOctants; ++o) d8[o] = toFloatClamped(sum[o] / 8.0 - mean);
}

// ---------------------------------------------------------------------------
// zstd body: the shared frame rules (zstd_frame.h).

/// Per-thread buffer for a decompressed body (at most 6 bytes per block plus
/// 12, far below the brick size).
std::span<std::byte> threadScratch(std::size_t size) {
  thread_local std::vector<std::byte> scratch;
  if (scratch.size() < size) scratch.resize(size);
  return {scratch.data(), size};
}

/// zstd frame of `body`, or empty if it would not be smaller.
std::vector<std::byte> compressBody(std::span<const std::byte> body) {
  std::vector<std::byte> frame;
  compressFrame(body, kZstdLevel, frame, "vq");
  if (frame.size() >= body.size()) return {};
  return frame;
}

// ---------------------------------------------------------------------------
// State bytes (brickstore/FORMAT.md, "vq (id 4)", "State").

[[noreturn]] void badState(const std::string& what) {
  throw CodecError(Errc::kBadCodecState, "vq: codec state " + what);
}

bool validCodebookSize(std::uint32_t size) {
  return std::find(std::begin(kCodebookSizes), std::end(kCodebookSizes), size) !=
         std::end(kCodebookSizes);
}

std::vector<std::byte> encodeState(const Codebooks& b) {
  std::vector<std::byte> out(kStateHeaderSize + 4 * (b.cb8.size() + b.cb64.size()));
  std::memcpy(out.data(), kStateMagic.data(), kStateMagic.size());
  out[4] = std::byte{kStateVersion};
  put<std::uint32_t>(out.data() + 8, b.size8);
  put<std::uint32_t>(out.data() + 12, b.size64);
  std::memcpy(out.data() + kStateHeaderSize, b.cb8.data(), 4 * b.cb8.size());
  std::memcpy(out.data() + kStateHeaderSize + 4 * b.cb8.size(), b.cb64.data(), 4 * b.cb64.size());
  return out;
}

std::shared_ptr<const Codebooks> parseState(std::span<const std::byte> s) {
  if (s.size() < kStateHeaderSize)
    badState("of " + std::to_string(s.size()) + " bytes is shorter than its 16-byte header");
  if (std::memcmp(s.data(), kStateMagic.data(), kStateMagic.size()) != 0)
    badState("does not start with the magic 'VQCB'");
  if (std::to_integer<std::uint8_t>(s[4]) != kStateVersion)
    badState("version " + std::to_string(std::to_integer<int>(s[4])) + " is not 1");
  if (s[5] != std::byte{0} || s[6] != std::byte{0} || s[7] != std::byte{0})
    badState("has reserved bytes 5..7 set");
  auto b = std::make_shared<Codebooks>();
  b->size8 = get<std::uint32_t>(s.data() + 8);
  b->size64 = get<std::uint32_t>(s.data() + 12);
  if (!validCodebookSize(b->size8) || !validCodebookSize(b->size64))
    badState("has codebook sizes " + std::to_string(b->size8) + " and " +
             std::to_string(b->size64) + " (each must be 256, 1024 or 4096)");
  const std::size_t floats =
      std::size_t(b->size8) * kOctants + std::size_t(b->size64) * kBlockVoxels;
  if (s.size() != kStateHeaderSize + 4 * floats)
    badState("is " + std::to_string(s.size()) + " bytes, its codebook sizes need " +
             std::to_string(kStateHeaderSize + 4 * floats));
  b->cb8.resize(std::size_t(b->size8) * kOctants);
  b->cb64.resize(std::size_t(b->size64) * kBlockVoxels);
  std::memcpy(b->cb8.data(), s.data() + kStateHeaderSize, 4 * b->cb8.size());
  std::memcpy(b->cb64.data(), s.data() + kStateHeaderSize + 4 * b->cb8.size(), 4 * b->cb64.size());
  for (float v : b->cb8)
    if (!std::isfinite(v)) badState("has a non-finite 8-vector codebook value");
  for (float v : b->cb64)
    if (!std::isfinite(v)) badState("has a non-finite 64-vector codebook value");
  for (std::size_t c = 0; c < kOctants; ++c)
    if (std::bit_cast<std::uint32_t>(b->cb8[c]) != 0) badState("8-vector entry 0 is not +0 zeros");
  for (std::size_t c = 0; c < kBlockVoxels; ++c)
    if (std::bit_cast<std::uint32_t>(b->cb64[c]) != 0)
      badState("64-vector entry 0 is not +0 zeros");
  b->index();
  return b;
}

// ---------------------------------------------------------------------------
// The payload geometry of a brick shape.

struct Layout {
  std::uint32_t nbx = 0, nby = 0, nbz = 0;
  std::size_t blocks = 0;
  std::size_t meanWidth = 1, index8Width = 1, index64Width = 1;
  std::size_t meansOffset = 0, index8Offset = 0, index64Offset = 0, bodySize = 0;

  Layout(const BrickShape& s, const Codebooks& b)
      : nbx((s.nx + 3) / 4),
        nby((s.ny + 3) / 4),
        nbz((s.nz + 3) / 4),
        blocks(std::size_t(nbx) * nby * nbz),
        meanWidth(s.type == VoxelType::kU8 ? 1 : 2),
        index8Width(b.size8 > kNarrowIndexLimit ? 2 : 1),
        index64Width(b.size64 > kNarrowIndexLimit ? 2 : 1) {
    index8Offset = pad4(blocks * meanWidth);
    index64Offset = index8Offset + pad4(blocks * index8Width);
    bodySize = index64Offset + pad4(blocks * index64Width);
  }

  VqBodyLayout toPublic() const {
    return {nbx,         nby,          nbz,          blocks,        meanWidth,
            index8Width, index64Width, index8Offset, index64Offset, bodySize};
  }

  std::uint8_t flags() const {
    return std::uint8_t((meanWidth == 2 ? kFlagWideMeans : 0) |
                        (index8Width == 2 ? kFlagWideIndex8 : 0) |
                        (index64Width == 2 ? kFlagWideIndex64 : 0));
  }
};

std::uint32_t readUnsigned(const std::byte* p, std::size_t width) {
  return width == 1 ? std::to_integer<std::uint32_t>(*p) : get<std::uint16_t>(p);
}
void writeUnsigned(std::byte* p, std::size_t width, std::uint32_t v) {
  if (width == 1)
    *p = std::byte(v);
  else
    put<std::uint16_t>(p, std::uint16_t(v));
}

bool isNonFiniteBits(std::uint32_t bits) {
  return (bits & 0x7F800000u) == 0x7F800000u;
}

template <typename T>
bool integralInRange(float v) {
  return v == std::floor(v) && double(v) >= double(std::numeric_limits<T>::lowest()) &&
         double(v) <= double(std::numeric_limits<T>::max());
}

class VqCodec final : public Codec {
 public:
  VqCodec(std::uint32_t codebookSize, bool zstd, int iterations,
          std::shared_ptr<const Codebooks> books)
      : codebookSize_(codebookSize),
        zstd_(zstd),
        iterations_(iterations),
        books_(std::move(books)) {}

  std::string_view id() const override { return "vq"; }
  bool lossless() const override { return false; }

  std::optional<TrainingRequest> trainingRequest() const override {
    if (books_) return std::nullopt;
    return TrainingRequest{kBlockEdge, kMaxTrainingBlocks};
  }

  std::vector<std::byte> state() const override {
    return books_ ? encodeState(*books_) : std::vector<std::byte>{};
  }

  std::unique_ptr<Codec> trained(const TrainingSample& sample) const override {
    if (sample.blockEdge != kBlockEdge)
      throw CodecError(Errc::kBadParameter, "vq: training blocks must be 4^3 voxels, got edge " +
                                                std::to_string(sample.blockEdge));
    if (sample.voxels.size() % sample.blockBytes() != 0)
      throw CodecError(Errc::kSizeMismatch, "vq: training sample of " +
                                                std::to_string(sample.voxels.size()) +
                                                " bytes is not a whole number of blocks");
    const std::size_t n = sample.blockCount();
    // Centred blocks (voxels minus the block mean) and their 8-vectors.
    std::vector<float> centred(n * kBlockVoxels), vec8(n * kOctants);
    visitVoxelType(sample.type, [&]<typename T>() {
      const BrickShape blockShape{sample.type, kBlockEdge, kBlockEdge, kBlockEdge};
      std::array<double, kBlockVoxels> x{};
      for (std::size_t i = 0; i < n; ++i) {
        const T* v = reinterpret_cast<const T*>(sample.voxels.data() + i * sample.blockBytes());
        const double mean = loadBlock(v, blockShape, 0, 0, 0, x.data());
        octantVector(x.data(), mean, &vec8[i * kOctants]);
        for (std::size_t k = 0; k < kBlockVoxels; ++k)
          centred[i * kBlockVoxels + k] = toFloatClamped(x[k] - mean);
      }
    });
    WorkerPool serial(1);
    WorkerPool& pool = sample.pool ? *sample.pool : serial;
    auto books = std::make_shared<Codebooks>();
    books->size8 = books->size64 = codebookSize_;
    books->cb8 = trainCodebook<kOctants>(vec8, codebookSize_, iterations_, pool);
    // The 64-vectors are what remains after the quantised 8-vector, which is
    // exactly what the encoder will quantise with the second codebook.
    std::vector<float>& residual = centred;
    books->search8 = CodebookSearch<kOctants>(books->cb8.data(), books->size8);
    pool.parallelChunks(n, kAssignChunk, [&](std::size_t begin, std::size_t end) {
      for (std::size_t i = begin; i < end; ++i) {
        const float* e =
            &books->cb8[std::size_t(books->search8.nearest(&vec8[i * kOctants], nullptr)) *
                        kOctants];
        for (std::size_t k = 0; k < kBlockVoxels; ++k)
          residual[i * kBlockVoxels + k] -= e[kOctantOf[k]];
      }
    });
    books->cb64 = trainCodebook<kBlockVoxels>(residual, codebookSize_, iterations_, pool);
    books->search64 = CodebookSearch<kBlockVoxels>(books->cb64.data(), books->size64);
    return std::make_unique<VqCodec>(codebookSize_, zstd_, iterations_, std::move(books));
  }

  std::vector<std::byte> encode(const BrickShape& shape,
                                std::span<const std::byte> voxels) const override {
    if (voxels.size() != shape.byteSize())
      throw CodecError(Errc::kSizeMismatch, "vq: encode got " + std::to_string(voxels.size()) +
                                                " bytes for a " + shape.toString() + " brick (" +
                                                std::to_string(shape.byteSize()) + " bytes)");
    if (!books_)
      throw CodecError(Errc::kMissingCodecState,
                       "vq: encode before training (the codec needs its codebooks)");
    if (shape.nx > kMaxExtent || shape.ny > kMaxExtent || shape.nz > kMaxExtent)
      throw CodecError(Errc::kBadParameter,
                       "vq: " + shape.toString() + " brick exceeds 65535 voxels per axis");
    return visitVoxelType(shape.type, [&]<typename T>() { return encodeTyped<T>(shape, voxels); });
  }

  std::error_code decode(const BrickShape& shape, std::span<const std::byte> payload,
                         std::span<std::byte> out) const override {
    if (out.size() != shape.byteSize()) return Errc::kSizeMismatch;
    if (!books_) return Errc::kMissingCodecState;
    return visitVoxelType(shape.type,
                          [&]<typename T>() { return decodeTyped<T>(shape, payload, out); });
  }

 private:
  template <typename T>
  std::vector<std::byte> encodeTyped(const BrickShape& shape,
                                     std::span<const std::byte> bytes) const {
    const Codebooks& b = *books_;
    const Layout lay(shape, b);
    const T* voxels = reinterpret_cast<const T*>(bytes.data());
    const std::size_t count = shape.voxelCount();

    // Finite range (the decoder's clamp) and the exact runs of non-finite voxels.
    float lo = std::numeric_limits<float>::infinity(), hi = -lo;
    struct Run {
      std::uint32_t start, length, bits;
    };
    std::vector<Run> runs;
    for (std::size_t i = 0; i < count; ++i) {
      const T v = voxels[i];
      if constexpr (std::is_floating_point_v<T>) {
        if (!std::isfinite(v)) {
          const std::uint32_t bits = std::bit_cast<std::uint32_t>(v);
          if (!runs.empty() && runs.back().bits == bits &&
              runs.back().start + runs.back().length == i)
            ++runs.back().length;
          else
            runs.push_back({std::uint32_t(i), 1, bits});
          continue;
        }
      }
      lo = std::min(lo, float(v));
      hi = std::max(hi, float(v));
    }
    if (lo > hi) lo = hi = 0;

    // Block means, quantised over the brick's range of means.
    std::vector<double> blockVoxels(lay.blocks * kBlockVoxels);
    std::vector<double> means(lay.blocks);
    for (std::uint32_t bz = 0, n = 0; bz < lay.nbz; ++bz)
      for (std::uint32_t by = 0; by < lay.nby; ++by)
        for (std::uint32_t bx = 0; bx < lay.nbx; ++bx, ++n)
          means[n] =
              loadBlock(voxels, shape, bx, by, bz, &blockVoxels[std::size_t(n) * kBlockVoxels]);
    const double meanLo = lay.blocks ? *std::min_element(means.begin(), means.end()) : 0.0;
    const double meanHi = lay.blocks ? *std::max_element(means.begin(), means.end()) : 0.0;
    const std::uint32_t qMax = lay.meanWidth == 1 ? 255u : 65535u;
    const float base = toFloatClamped(meanLo);
    const float step = toFloatClamped((meanHi - meanLo) / qMax);

    std::vector<std::byte> body(lay.bodySize);
    for (std::size_t n = 0; n < lay.blocks; ++n) {
      std::uint32_t q = 0;
      if (step > 0)
        q = std::uint32_t(
            std::clamp(std::round((means[n] - double(base)) / double(step)), 0.0, double(qMax)));
      const float mean = base + float(q) * step;
      const double* x = &blockVoxels[n * kBlockVoxels];
      std::array<float, kOctants> d8{};
      octantVector(x, double(mean), d8.data());
      const std::uint32_t i8 = b.search8.nearest(d8.data(), nullptr);
      const float* e8 = &b.cb8[std::size_t(i8) * kOctants];
      // Target of the second codebook: what the decoder's first two terms miss,
      // computed with the decoder's own f32 arithmetic.
      std::array<float, kBlockVoxels> r{};
      for (std::size_t v = 0; v < kBlockVoxels; ++v)
        r[v] = toFloatClamped(x[v] - double(mean + e8[kOctantOf[v]]));
      const std::uint32_t i64 = b.search64.nearest(r.data(), nullptr);
      writeUnsigned(body.data() + n * lay.meanWidth, lay.meanWidth, q);
      writeUnsigned(body.data() + lay.index8Offset + n * lay.index8Width, lay.index8Width, i8);
      writeUnsigned(body.data() + lay.index64Offset + n * lay.index64Width, lay.index64Width, i64);
    }

    std::vector<std::byte> frame;
    if (zstd_) frame = compressBody(body);
    const std::span<const std::byte> stored =
        frame.empty() ? std::span<const std::byte>(body) : frame;
    std::vector<std::byte> payload(kHeaderSize + kRunSize * runs.size() + stored.size());
    payload[0] = std::byte(lay.flags() | (frame.empty() ? 0 : kFlagZstd));
    put<std::uint32_t>(payload.data() + 4, std::uint32_t(runs.size()));
    put<std::uint16_t>(payload.data() + 8, std::uint16_t(shape.nx));
    put<std::uint16_t>(payload.data() + 10, std::uint16_t(shape.ny));
    put<std::uint16_t>(payload.data() + 12, std::uint16_t(shape.nz));
    put<float>(payload.data() + 16, base);
    put<float>(payload.data() + 20, step);
    put<float>(payload.data() + 24, lo);
    put<float>(payload.data() + 28, hi);
    std::byte* p = payload.data() + kHeaderSize;
    for (const Run& run : runs) {
      put<std::uint32_t>(p, run.start);
      put<std::uint32_t>(p + 4, run.length);
      put<std::uint32_t>(p + 8, run.bits);
      p += kRunSize;
    }
    std::memcpy(p, stored.data(), stored.size());
    return payload;
  }

 public:
  /// Codebooks and the unpacked arrays of a payload (vq.h); nullopt untrained.
  std::optional<VqCodebooks> codebooks() const {
    if (!books_) return std::nullopt;
    return VqCodebooks{books_->size8, books_->size64, books_->cb8, books_->cb64};
  }

  std::error_code unpack(const BrickShape& shape, std::span<const std::byte> payload,
                         VqBrickArrays& arrays) const {
    if (!books_) return Errc::kMissingCodecState;
    return visitVoxelType(shape.type,
                          [&]<typename T>() { return unpackTyped<T>(shape, payload, arrays); });
  }

 private:
  /// Checks a payload and entropy-decodes its body: every field is checked
  /// before any output is written (decodeTyped and the GPU decoder share it).
  template <typename T>
  std::error_code unpackTyped(const BrickShape& shape, std::span<const std::byte> payload,
                              VqBrickArrays& arrays) const {
    const Codebooks& b = *books_;
    const Layout lay(shape, b);
    const std::size_t count = shape.voxelCount();
    if (payload.size() < kHeaderSize) return Errc::kTruncatedPayload;

    // Header.
    const auto flags = std::to_integer<std::uint8_t>(payload[0]);
    if ((flags & ~kKnownFlags) != 0 || payload[1] != std::byte{0} || payload[2] != std::byte{0} ||
        payload[3] != std::byte{0})
      return Errc::kBadPayloadHeader;
    if ((flags & ~kFlagZstd) != lay.flags()) return Errc::kBadPayloadHeader;
    const std::uint32_t runCount = get<std::uint32_t>(payload.data() + 4);
    if (get<std::uint16_t>(payload.data() + 14) != 0) return Errc::kBadPayloadHeader;
    const float base = get<float>(payload.data() + 16);
    const float step = get<float>(payload.data() + 20);
    const float lo = get<float>(payload.data() + 24);
    const float hi = get<float>(payload.data() + 28);
    if (get<std::uint16_t>(payload.data() + 8) != shape.nx ||
        get<std::uint16_t>(payload.data() + 10) != shape.ny ||
        get<std::uint16_t>(payload.data() + 12) != shape.nz)
      return Errc::kSizeMismatch;
    if (!std::is_floating_point_v<T> && runCount != 0) return Errc::kBadPayloadHeader;
    if (runCount > count) return Errc::kBadPayloadHeader;
    if (!std::isfinite(base) || !std::isfinite(step) || !(step >= 0) || !std::isfinite(lo) ||
        !std::isfinite(hi) || !(lo <= hi))
      return Errc::kBadPayloadHeader;
    if constexpr (!std::is_floating_point_v<T>)
      if (!integralInRange<T>(lo) || !integralInRange<T>(hi)) return Errc::kBadPayloadHeader;

    // Run list (raw, so a decoder needs no memory for it), then the body.
    const std::size_t runBytes = kRunSize * std::size_t(runCount);
    if (payload.size() - kHeaderSize < runBytes) return Errc::kTruncatedPayload;
    const std::byte* runs = payload.data() + kHeaderSize;
    const std::span<const std::byte> stored = payload.subspan(kHeaderSize + runBytes);
    std::span<const std::byte> body;
    if (flags & kFlagZstd) {
      if (auto ec = decompressBody(stored, lay.bodySize, body)) return ec;
    } else {
      if (stored.size() < lay.bodySize) return Errc::kTruncatedPayload;
      if (stored.size() > lay.bodySize) return Errc::kTrailingBytes;
      body = stored;
    }

    auto zeroPadded = [&](std::size_t from, std::size_t to) {
      for (std::size_t i = from; i < to; ++i)
        if (body[i] != std::byte{0}) return false;
      return true;
    };
    if (!zeroPadded(lay.blocks * lay.meanWidth, lay.index8Offset) ||
        !zeroPadded(lay.index8Offset + lay.blocks * lay.index8Width, lay.index64Offset) ||
        !zeroPadded(lay.index64Offset + lay.blocks * lay.index64Width, lay.bodySize))
      return Errc::kBadPayloadHeader;
    for (std::size_t n = 0; n < lay.blocks; ++n)
      if (readUnsigned(body.data() + lay.index8Offset + n * lay.index8Width, lay.index8Width) >=
              b.size8 ||
          readUnsigned(body.data() + lay.index64Offset + n * lay.index64Width, lay.index64Width) >=
              b.size64)
        return Errc::kBadPayloadHeader;
    std::uint64_t previousEnd = 0;
    for (std::uint32_t r = 0; r < runCount; ++r) {
      const std::uint64_t start = get<std::uint32_t>(runs + kRunSize * r);
      const std::uint64_t length = get<std::uint32_t>(runs + kRunSize * r + 4);
      const std::uint32_t bits = get<std::uint32_t>(runs + kRunSize * r + 8);
      if (length == 0 || start < previousEnd || start + length > count || !isNonFiniteBits(bits))
        return Errc::kBadPayloadHeader;
      previousEnd = start + length;
    }
    arrays.layout = lay.toPublic();
    arrays.base = base;
    arrays.step = step;
    arrays.lo = lo;
    arrays.hi = hi;
    arrays.runCount = runCount;
    arrays.body = body;
    return {};
  }

  template <typename T>
  std::error_code decodeTyped(const BrickShape& shape, std::span<const std::byte> payload,
                              std::span<std::byte> out) const {
    const Codebooks& b = *books_;
    const Layout lay(shape, b);
    VqBrickArrays arrays;
    if (const std::error_code ec = unpackTyped<T>(shape, payload, arrays)) return ec;
    const std::uint32_t runCount = arrays.runCount;
    const float base = arrays.base, step = arrays.step, lo = arrays.lo, hi = arrays.hi;
    const std::byte* runs = payload.data() + kHeaderSize;
    const std::span<const std::byte> body = arrays.body;

    // Reconstruction: mean + 8-vector[octant] + 64-vector[voxel], clamped.
    T* dst = reinterpret_cast<T*>(out.data());
    for (std::uint32_t bz = 0, n = 0; bz < lay.nbz; ++bz)
      for (std::uint32_t by = 0; by < lay.nby; ++by)
        for (std::uint32_t bx = 0; bx < lay.nbx; ++bx, ++n) {
          const float mean = base + float(readUnsigned(body.data() + std::size_t(n) * lay.meanWidth,
                                                       lay.meanWidth)) *
                                        step;
          const float* e8 = &b.cb8[std::size_t(readUnsigned(body.data() + lay.index8Offset +
                                                                std::size_t(n) * lay.index8Width,
                                                            lay.index8Width)) *
                                   kOctants];
          const float* e64 = &b.cb64[std::size_t(readUnsigned(body.data() + lay.index64Offset +
                                                                  std::size_t(n) * lay.index64Width,
                                                              lay.index64Width)) *
                                     kBlockVoxels];
          const std::uint32_t x1 = std::min(4u, shape.nx - bx * 4),
                              y1 = std::min(4u, shape.ny - by * 4),
                              z1 = std::min(4u, shape.nz - bz * 4);
          for (std::uint32_t z = 0; z < z1; ++z)
            for (std::uint32_t y = 0; y < y1; ++y) {
              T* row =
                  dst + (std::size_t(bz * 4 + z) * shape.ny + (by * 4 + y)) * shape.nx + bx * 4;
              for (std::uint32_t x = 0; x < x1; ++x) {
                const std::size_t v = (z * 4 + y) * 4 + x;
                // fmin/fmax also turn an overflow (inf, or NaN from inf - inf) into the range.
                const float value =
                    std::fmax(lo, std::fmin(hi, (mean + e8[kOctantOf[v]]) + e64[v]));
                if constexpr (std::is_floating_point_v<T>)
                  row[x] = value;
                else
                  row[x] = T(std::round(value));
              }
            }
        }
    if constexpr (std::is_floating_point_v<T>)
      for (std::uint32_t r = 0; r < runCount; ++r) {
        const std::uint32_t start = get<std::uint32_t>(runs + kRunSize * r);
        const std::uint32_t length = get<std::uint32_t>(runs + kRunSize * r + 4);
        const float value = std::bit_cast<float>(get<std::uint32_t>(runs + kRunSize * r + 8));
        std::fill(dst + start, dst + start + length, value);
      }
    return {};
  }

  /// Checks and decompresses a zstd body of exactly `size` bytes (the shared
  /// frame rules of zstd_frame.h).
  static std::error_code decompressBody(std::span<const std::byte> frame, std::size_t size,
                                        std::span<const std::byte>& body) {
    const std::span<std::byte> target = threadScratch(size);
    if (const std::error_code ec = decompressFrame(frame, target)) return ec;
    body = target;
    return {};
  }

  std::uint32_t codebookSize_;
  bool zstd_;
  int iterations_;                          // LBG iterations per codebook when trained
  std::shared_ptr<const Codebooks> books_;  // null until trained
};

}  // namespace

CodecRegistry::Entry vqCodecEntry() {
  return {
      .id = "vq",
      .numericId = 4,
      .summary = "vector quantisation, Schneider & Westermann (lossy, trained codebooks)",
      .parameters =
          "codebook: 256|1024|4096 (default 256); zstd: 0|1 (default 1); iterations: "
          "1..100 LBG iterations (default 6)",
      .factory = [](const CodecParams& params) -> std::unique_ptr<Codec> {
        const ParamReader reader("vq", params, {"codebook", "zstd", "iterations"});
        const auto size = std::uint32_t(reader.integer("codebook", 1, 1 << 20, 256));
        if (!validCodebookSize(size))
          throw CodecError(Errc::kBadParameter,
                           "vq: codebook must be one of 256, 1024, 4096, got '" +
                               params.find("codebook")->second + "'");
        const bool zstd = reader.integer("zstd", 0, 1, 1) != 0;
        const int iterations = int(reader.integer("iterations", 1, 100, kDefaultLbgIterations));
        return std::make_unique<VqCodec>(size, zstd, iterations, nullptr);
      },
      .stateFactory = [](std::span<const std::byte> state) -> std::unique_ptr<Codec> {
        std::shared_ptr<const Codebooks> books = parseState(state);
        const std::uint32_t size = books->size64;
        return std::make_unique<VqCodec>(size, true, kDefaultLbgIterations, std::move(books));
      },
  };
}

}  // namespace volstream::codec::detail

namespace volstream::codec {

VqBodyLayout vqBodyLayout(const BrickShape& shape, const VqCodebooks& books) {
  detail::Codebooks sizes;
  sizes.size8 = books.size8;
  sizes.size64 = books.size64;
  return detail::Layout(shape, sizes).toPublic();
}

std::optional<VqCodebooks> vqCodebooks(const Codec& codec) {
  const auto* vq = dynamic_cast<const detail::VqCodec*>(&codec);
  if (!vq) return std::nullopt;
  return vq->codebooks();
}

std::error_code vqUnpack(const Codec& codec, const BrickShape& shape,
                         std::span<const std::byte> payload, VqBrickArrays& out) {
  const auto* vq = dynamic_cast<const detail::VqCodec*>(&codec);
  if (!vq) return Errc::kMissingCodecState;
  return vq->unpack(shape, payload, out);
}

}  // namespace volstream::codec
