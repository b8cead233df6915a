#include <volstream/render/lod_selection.h>

#include <algorithm>
#include <cmath>
#include <queue>

namespace volstream::render {

using brickstore::BrickKey;

LodSelector::LodSelector(const brickstore::Store& store) : store_(store) {
  const auto& layout = store.layout();
  subtree_.resize(layout.totalBricks());
  for (std::uint64_t n = 0; n < layout.totalBricks(); ++n)
    subtree_[n] = {store.info(n).min, store.info(n).max};
  // Bottom-up: children (level L-1) are final before their parent (level L).
  for (int level = 1; level < layout.levelCount(); ++level) {
    const std::uint64_t first = layout.firstIndexOfLevel(level);
    for (std::uint64_t n = first; n < first + layout.brickCount(level); ++n) {
      auto& range = subtree_[n];
      for (const BrickKey& child : layout.children(layout.keyAt(n))) {
        const auto& c = subtree_[layout.linearIndex(child)];
        range.first = std::min(range.first, c.first);
        range.second = std::max(range.second, c.second);
      }
    }
  }
}

Box3 LodSelector::nodeBox(const BrickKey& key) const {
  const auto fp = store_.layout().footprint(key);
  const auto& s = store_.header().spacing;
  return {{double(fp.lo[0]) * s[0], double(fp.lo[1]) * s[1], double(fp.lo[2]) * s[2]},
          {double(fp.hi[0]) * s[0], double(fp.hi[1]) * s[1], double(fp.hi[2]) * s[2]}};
}

std::pair<float, float> LodSelector::subtreeRange(const BrickKey& key) const {
  return subtree_[store_.layout().linearIndex(key)];
}

Selection LodSelector::select(const CameraFrame& camera, const TransferFunction& tf,
                              const SelectionSettings& settings) const {
  const auto& layout = store_.layout();
  const auto& spacing = store_.header().spacing;
  const double maxSpacing = std::max({spacing[0], spacing[1], spacing[2]});
  Selection out;

  // Screen size of one voxel of `key`, at the box's nearest depth along the view
  // direction (projective classification, ch. 48.1). A box reaching the eye
  // plane gets +inf: it must be refined as far as the data goes.
  auto projectedVoxel = [&](const BrickKey& key, const Box3& box) {
    const double voxel = std::ldexp(maxSpacing, int(key.level));
    if (camera.orthographic()) return voxel / camera.pixelSizeAt(1.0);
    double depth = INFINITY;
    for (int c = 0; c < 8; ++c) {
      const Vec3 p{(c & 1) ? box.hi.x : box.lo.x, (c & 2) ? box.hi.y : box.lo.y,
                   (c & 4) ? box.hi.z : box.lo.z};
      depth = std::min(depth, dot(camera.forward(), p - camera.eye()));
    }
    if (box.contains(camera.eye()) || depth <= 0) return double(INFINITY);
    return voxel / camera.pixelSizeAt(depth);
  };

  struct Candidate {
    SelectedNode node;
    bool operator<(const Candidate& o) const {
      if (node.projectedVoxelPx != o.node.projectedVoxelPx)
        return node.projectedVoxelPx < o.node.projectedVoxelPx;
      return node.key > o.node.key;  // deterministic ties
    }
  };
  std::priority_queue<Candidate> open;

  // Classifies a node: dropped (outside the frustum), final and empty (nothing
  // visible in its subtree), or a candidate for drawing / refining.
  auto consider = [&](const BrickKey& key, std::vector<Candidate>& candidates) {
    ++out.visited;
    const Box3 box = nodeBox(key);
    // (A node the plane only touches is kept: rounding must not open a gap.)
    if (!camera.mayBeVisible(box) ||
        (settings.plane && !settings.plane->intersects(box, 1e-6 * length(box.extent())))) {
      ++out.culledFrustum;
      return;
    }
    SelectedNode node{key, false, projectedVoxel(key, box)};
    if (settings.emptySpaceCulling) {
      const auto [lo, hi] = subtreeRange(key);
      if (!tf.anyVisible(lo, hi)) {
        ++out.culledEmpty;
        node.empty = true;
        out.nodes.push_back(node);
        return;
      }
    }
    candidates.push_back({node});
  };

  std::vector<Candidate> fresh;
  consider(BrickKey{std::uint32_t(layout.levelCount() - 1), 0, 0, 0}, fresh);
  std::size_t drawn = fresh.size();
  for (auto& c : fresh) open.push(c);

  auto finalise = [&](SelectedNode node) {
    // A drawn node whose own range is invisible is sampled nowhere: mark it
    // empty so rays leap over it whole (ch. 50.2).
    if (settings.emptySpaceCulling) {
      const auto* info = store_.find(node.key);
      if (!tf.anyVisible(info->min, info->max)) node.empty = true;
    }
    if (node.empty) --drawn;
    out.nodes.push_back(node);
  };

  while (!open.empty()) {
    const SelectedNode node = open.top().node;
    open.pop();
    const auto* info = store_.find(node.key);
    // DESIGN.md "Rendering model": refine while the projected voxel exceeds
    // the pixel tolerance (ch. 48.1) OR the stored error exceeds the budget.
    // A negative budget ignores errors; an unmeasured (NaN) error refines by
    // footprint alone.
    const bool errorAbove = settings.errorBudget >= 0 && !std::isnan(info->maxError) &&
                            double(info->maxError) > settings.errorBudget;
    const bool refine =
        node.key.level > 0 && (node.projectedVoxelPx > settings.lodTolerancePx || errorAbove);
    if (!refine) {
      finalise(node);
      continue;
    }
    fresh.clear();
    const std::size_t emptyBefore = out.nodes.size();
    const std::uint64_t visitedBefore = out.visited, frustumBefore = out.culledFrustum,
                        emptyCulledBefore = out.culledEmpty;
    for (const BrickKey& child : layout.children(node.key)) consider(child, fresh);
    if (drawn - 1 + fresh.size() > settings.maxBricks) {
      // Over the cache's capacity: undo the children and keep this node.
      out.nodes.resize(emptyBefore);
      out.visited = visitedBefore;
      out.culledFrustum = frustumBefore;
      out.culledEmpty = emptyCulledBefore;
      out.budgetLimited = true;
      finalise(node);
      continue;
    }
    drawn = drawn - 1 + fresh.size();
    for (auto& c : fresh) open.push(c);
  }
  out.drawn = drawn;
  return out;
}

}  // namespace volstream::render
