// Set-partitioning coder of quantised wavelet coefficients (private to
// codec/): the coefficient stage of the wavelet codec's kind 4
// (brickstore/FORMAT.md, "wavelet", "Kind 4: octree coefficients").
//
// The idea is SPECK's (Islam & Pearlman, "An embedded and efficient
// low-complexity hierarchical image coder", 1999; in 3D as in NCAR's SPERR):
// each subband is a set that is split into octants until single coefficients
// remain, and a set costs almost nothing while it is insignificant. SPECK
// codes, plane by plane, whether each set becomes significant at that plane;
// here the same decisions are made depth first: for every set the coder codes
// its *width* (the bit length of its largest magnitude) given its parent's
// width P, as the unary decisions "width < P - k" for k = 0, 1, ..., which is
// exactly the sequence of significance tests SPECK makes on that set from
// plane P - 1 down. A parent's width is attained by one of its children, so
// when every child but the last is narrower the last child's width is implied.
// At a single coefficient of width n the n - 1 bits below its leading one and
// the sign follow. All decisions go through the adaptive binary range coder
// (range_coder.h) with contexts chosen by set size, subband level, k, P and
// the neighbourhood (a set: its previous sibling's significance; a single
// coefficient: how many of its causal x, y, z neighbours are nonzero, the
// context idea of EBCOT / JPEG 2000, Taubman 2000);
// the low refinement bits and the signs are direct bits. One depth-first pass
// and no lists, so the decoder is a single walk over the coefficients.
#pragma once

#include <algorithm>
#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "range_coder.h"
#include "wavelet_transform.h"

namespace volstream::codec::detail {

/// Largest width (bit length of a magnitude) kind 4 allows.
inline constexpr int kMaxOctreeWidth = 25;

/// The adaptive models of one brick; every brick starts from the initial state.
class OctreeModels {
 public:
  static constexpr int kSizeClasses = 14;  // floor(log2(set volume)) capped at 12; 13: a subband
  static constexpr int kBandClasses = 7;   // 0: coarsest low band; j: detail level min(j, 6)
  static constexpr int kKClasses = 4;      // min(k, 3)
  static constexpr int kPClasses = 3;      // min(P - 1, 2)
  // Sets: 0 first child, 1 previous sibling of width 0, 2 otherwise; single
  // coefficients: 3 + how many of the (x-1), (y-1), (z-1) neighbours in the
  // subband are nonzero (all decoded earlier in this order).
  static constexpr int kSiblingClasses = 7;
  static constexpr int kRefineWidths = 8;  // min(n - 2, 7)
  static constexpr int kModelledRefinements = 2;

  BitModel& width(int sizeClass, int bandClass, int k, int parentWidth, int sibling) {
    return width_[std::size_t(sibling)][std::size_t(sizeClass)][std::size_t(bandClass)]
                 [std::size_t(std::min(k, 3))][std::size_t(std::min(parentWidth - 1, 2))];
  }
  BitModel& refine(int bandClass, int n, int which) {
    return refine_[std::size_t(bandClass)][std::size_t(std::min(n - 2, kRefineWidths - 1))]
                  [std::size_t(which)];
  }

 private:
  std::array<
      std::array<std::array<std::array<std::array<BitModel, kPClasses>, kKClasses>, kBandClasses>,
                 kSizeClasses>,
      kSiblingClasses>
      width_{};
  std::array<std::array<std::array<BitModel, kModelledRefinements>, kRefineWidths>, kBandClasses>
      refine_{};
};

/// A box of the coefficient array (packed layout, x fastest).
struct OctreeBox {
  std::array<std::uint32_t, 3> origin{};
  std::array<std::uint32_t, 3> size{};
  std::size_t volume() const { return std::size_t(size[0]) * size[1] * size[2]; }
};

inline int sizeClassOf(const OctreeBox& box) {
  return std::min(int(std::bit_width(box.volume())) - 1, 12);
}

inline int bandClassOf(const WaveletPlan& plan, const WaveletPlan::Box& band) {
  return band.level == plan.levels + 1 ? 0 : std::min(band.level, 6);
}

/// The children of `box` (volume > 1) in coding order: every axis of extent
/// s >= 2 splits into [0, ceil(s/2)) and [ceil(s/2), s); children in z, y, x
/// order of their halves, x fastest. Returns the count (2, 4 or 8).
inline int splitBox(const OctreeBox& box, std::array<OctreeBox, 8>& children) {
  std::array<std::array<std::uint32_t, 2>, 3> lo{}, len{};
  std::array<int, 3> parts{};
  for (std::size_t a = 0; a < 3; ++a) {
    const std::uint32_t s = box.size[a];
    if (s >= 2) {
      const std::uint32_t first = (s + 1) / 2;
      lo[a] = {box.origin[a], box.origin[a] + first};
      len[a] = {first, s - first};
      parts[a] = 2;
    } else {
      lo[a] = {box.origin[a], 0};
      len[a] = {s, 0};
      parts[a] = 1;
    }
  }
  int count = 0;
  for (int z = 0; z < parts[2]; ++z)
    for (int y = 0; y < parts[1]; ++y)
      for (int x = 0; x < parts[0]; ++x)
        children[std::size_t(count++)] = {
            {lo[0][std::size_t(x)], lo[1][std::size_t(y)], lo[2][std::size_t(z)]},
            {len[0][std::size_t(x)], len[1][std::size_t(y)], len[2][std::size_t(z)]}};
  return count;
}

/// The sets of one brick shape and level count in coding order (depth-first
/// preorder over the subbands), built once per thread and shape: encoder and
/// decoder walk the same array, so they cannot disagree about the order.
struct OctreeLayout {
  struct Node {
    std::uint32_t next = 0;   ///< index of the first node after this one's subtree
    std::uint32_t voxel = 0;  ///< a single coefficient: its index in the array
    std::uint16_t band = 0;   ///< subband (index into plan.bands)
    std::uint8_t ctx = 0;     ///< size class for the width models (13: a subband)
    std::uint8_t flags = 0;   ///< kLeaf | kLast
  };
  static constexpr std::uint8_t kLeaf = 1;  ///< a single coefficient
  static constexpr std::uint8_t kLast = 2;  ///< the last child of its parent (or the last subband)
  static constexpr std::uint8_t kHasX = 4;  ///< the (x-1) neighbour is in the same subband
  static constexpr std::uint8_t kHasY = 8;
  static constexpr std::uint8_t kHasZ = 16;

  std::array<std::uint32_t, 3> dims{};
  int levels = -1;
  std::vector<Node> nodes;
  std::vector<std::uint8_t> bandClass;  ///< per subband
  std::vector<WaveletPlan::Box> bandBoxes;
  int depth = 0;  ///< deepest nesting of sets

  static const OctreeLayout& forPlan(const WaveletPlan& plan) {
    thread_local OctreeLayout layout;
    if (layout.dims != plan.dims || layout.levels != plan.levels) layout.build(plan);
    return layout;
  }

 private:
  void build(const WaveletPlan& plan) {
    dims = plan.dims;
    levels = plan.levels;
    nodes.clear();
    bandClass.clear();
    bandBoxes = plan.bands;
    depth = 0;
    for (std::size_t b = 0; b < plan.bands.size(); ++b) {
      const WaveletPlan::Box& band = plan.bands[b];
      bandClass.push_back(std::uint8_t(bandClassOf(plan, band)));
      add(OctreeBox{band.origin, band.size}, std::uint16_t(b), 13, b + 1 == plan.bands.size(), 1);
    }
  }

  void add(const OctreeBox& box, std::uint16_t band, int ctx, bool last, int level) {
    depth = std::max(depth, level);
    const std::size_t self = nodes.size();
    Node node;
    node.band = band;
    node.ctx = std::uint8_t(ctx);
    const WaveletPlan::Box& b = bandBoxes[band];
    node.flags = std::uint8_t((last ? kLast : 0) | (box.volume() == 1 ? kLeaf : 0) |
                              (box.origin[0] > b.origin[0] ? kHasX : 0) |
                              (box.origin[1] > b.origin[1] ? kHasY : 0) |
                              (box.origin[2] > b.origin[2] ? kHasZ : 0));
    node.voxel = std::uint32_t((std::size_t(box.origin[2]) * dims[1] + box.origin[1]) * dims[0] +
                               box.origin[0]);
    nodes.push_back(node);
    if (box.volume() > 1) {
      std::array<OctreeBox, 8> children;
      const int count = splitBox(box, children);
      for (int c = 0; c < count; ++c)
        add(children[std::size_t(c)], band, sizeClassOf(children[std::size_t(c)]), c + 1 == count,
            level + 1);
    }
    nodes[self].next = std::uint32_t(nodes.size());
  }
};

/// The context class of a single coefficient from its causal neighbours.
inline int neighbourClass(const OctreeLayout::Node& nd, const std::uint8_t* nonzero, std::size_t nx,
                          std::size_t nxy) {
  int c = 3;
  if (nd.flags & OctreeLayout::kHasX) c += nonzero[nd.voxel - 1];
  if (nd.flags & OctreeLayout::kHasY) c += nonzero[nd.voxel - nx];
  if (nd.flags & OctreeLayout::kHasZ) c += nonzero[nd.voxel - nxy];
  return c;
}

// The walk's open sets, shared by encodeOctree and decodeOctree (both keep the
// same state, so they choose the same contexts): per nesting level the
// parent set's width, whether a child has reached it, the class of the last
// sibling coded, and the node index where the set ends.
struct OctreeWalk {
  struct Level {
    int parentWidth = 0;
    std::uint8_t reached = 0, sibling = 0;
    std::uint32_t end = 0;
  };
  std::vector<Level> levels;
  int depth = 0;

  // The root level: the brick's width over all `count` nodes.
  void start(int maxDepth, int top, std::size_t count) {
    levels.assign(std::size_t(maxDepth) + 1, Level{});
    depth = 0;
    levels[0] = {top, 0, 0, std::uint32_t(count)};
  }
  Level& current() { return levels[std::size_t(depth)]; }
  // A set of width `width` whose nodes end before node `next` opens.
  void enter(int width, std::uint32_t next) { levels[std::size_t(++depth)] = {width, 0, 0, next}; }
  // Closes every set that ends at node `i`.
  void leaveEnded(std::size_t i) {
    while (depth > 0 && i == levels[std::size_t(depth)].end) --depth;
  }
};

/// Encodes `q` (plan.dims voxels, |q| < 2^kMaxOctreeWidth) into `out`; returns
/// the brick's width (0: all zero, and then nothing is written).
template <typename I>
int encodeOctree(const WaveletPlan& plan, const I* q, std::vector<std::uint8_t>& out) {
  const OctreeLayout& layout = OctreeLayout::forPlan(plan);
  const auto& nodes = layout.nodes;
  const std::size_t count = nodes.size();
  // Widths of every set, children before parents (reverse preorder).
  std::vector<std::uint8_t> width(count);
  int top = 0;
  for (std::size_t i = count; i-- > 0;) {
    const auto& nd = nodes[i];
    if (nd.flags & OctreeLayout::kLeaf) {
      const I v = q[nd.voxel];
      width[i] =
          std::uint8_t(std::bit_width(v < 0 ? std::uint64_t(-std::int64_t(v)) : std::uint64_t(v)));
    } else {
      std::uint8_t w = 0;
      for (std::size_t c = i + 1; c < nd.next; c = nodes[c].next) w = std::max(w, width[c]);
      width[i] = w;
    }
  }
  for (std::size_t i = 0; i < count; i = nodes[i].next) top = std::max(top, int(width[i]));
  if (top == 0) return 0;

  RangeEncoder enc(out);
  OctreeModels models;
  OctreeWalk walk;
  walk.start(layout.depth, top, count);
  const std::size_t nx = plan.dims[0], nxy = std::size_t(plan.dims[0]) * plan.dims[1];
  std::vector<std::uint8_t> nonzero(nxy * plan.dims[2]);
  for (std::size_t i = 0; i < count;) {
    const auto& nd = nodes[i];
    OctreeWalk::Level& set = walk.current();
    const int P = set.parentWidth;
    const int w = width[i];
    const int bandClass = layout.bandClass[nd.band];
    const int sib = (nd.flags & OctreeLayout::kLeaf) ? neighbourClass(nd, nonzero.data(), nx, nxy)
                                                     : set.sibling;
    if (!((nd.flags & OctreeLayout::kLast) && !set.reached)) {
      // The width in unary from P: "w < P - k" for k = 0, 1, ... (SPECK's
      // significance tests of this set from plane P - 1 down).
      const int d = P - w;
      for (int k = 0; k < P; ++k) {
        const unsigned more = d > k ? 1u : 0u;
        enc.bit(models.width(nd.ctx, bandClass, k, P, sib), more);
        if (!more) break;
      }
    }
    if (w == P) set.reached = 1;
    set.sibling = w > 0 ? 2 : 1;
    if (w == 0) {
      i = nd.next;
    } else if (nd.flags & OctreeLayout::kLeaf) {
      const I v = q[nd.voxel];
      const auto m = std::uint32_t(v < 0 ? -std::int64_t(v) : std::int64_t(v));
      // The leading one (bit w - 1) is implied by the width.
      int bit = w - 2;
      for (int which = 0; which < OctreeModels::kModelledRefinements && bit >= 0; ++which, --bit)
        enc.bit(models.refine(bandClass, w, which), (m >> bit) & 1u);
      if (bit >= 0) enc.direct(m, bit + 1);
      enc.direct(v < 0 ? 1u : 0u, 1);
      nonzero[nd.voxel] = 1;
      ++i;
    } else {
      walk.enter(w, nd.next);
      ++i;
      continue;
    }
    walk.leaveEnded(i);
  }
  enc.finish();
  return top;
}

/// Decodes a stream written by encodeOctree for a brick of width `top` (1..
/// kMaxOctreeWidth) and calls emit(band, index, magnitude, negative) for every
/// nonzero coefficient (magnitude >= 1, each index once, in coding order).
/// Returns false for a stream that is not exactly an encoder's output.
template <typename Emit>
bool decodeOctree(const WaveletPlan& plan, int top, const std::uint8_t* data, std::size_t size,
                  Emit&& emit) {
  RangeDecoder dec(data, size);
  if (!dec.validStart()) return false;
  const OctreeLayout& layout = OctreeLayout::forPlan(plan);
  const auto& nodes = layout.nodes;
  const std::size_t count = nodes.size();
  OctreeModels models;
  // The nesting is bounded by the shape (every split halves an extent >= 2).
  thread_local OctreeWalk walk;
  thread_local std::vector<std::uint8_t> nonzero;
  walk.start(layout.depth, top, count);
  const std::size_t nx = plan.dims[0], nxy = std::size_t(plan.dims[0]) * plan.dims[1];
  nonzero.assign(nxy * plan.dims[2], 0);
  for (std::size_t i = 0; i < count;) {
    const auto& nd = nodes[i];
    OctreeWalk::Level& set = walk.current();
    const int P = set.parentWidth;
    const int bandClass = layout.bandClass[nd.band];
    int w = P;
    const int sib = (nd.flags & OctreeLayout::kLeaf) ? neighbourClass(nd, nonzero.data(), nx, nxy)
                                                     : set.sibling;
    if (!((nd.flags & OctreeLayout::kLast) && !set.reached)) {
      int k = 0;
      while (k < P && dec.bit(models.width(nd.ctx, bandClass, k, P, sib))) ++k;
      w = P - k;
    }
    if (w == P) set.reached = 1;
    set.sibling = w > 0 ? 2 : 1;
    if (w == 0) {
      i = nd.next;
    } else if (nd.flags & OctreeLayout::kLeaf) {
      std::uint32_t m = 1;
      int bit = w - 2;
      for (int which = 0; which < OctreeModels::kModelledRefinements && bit >= 0; ++which, --bit)
        m = (m << 1) | dec.bit(models.refine(bandClass, w, which));
      if (bit >= 0) m = (m << (bit + 1)) | dec.direct(bit + 1);
      const bool negative = dec.direct(1) != 0;
      nonzero[nd.voxel] = 1;
      emit(std::size_t(nd.band), std::size_t(nd.voxel), m, negative);
      ++i;
    } else {
      walk.enter(w, nd.next);
      ++i;
      continue;
    }
    walk.leaveEnded(i);
  }
  return dec.finishedExactly();
}

}  // namespace volstream::codec::detail
