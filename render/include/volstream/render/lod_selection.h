// Multi-resolution selection, once per frame: which octree nodes a view needs
// (course notes ch. 47 "Multi-Resolution Volume Rendering": top-down traversal
// from the root; ch. 48.1: Guthe's projective classification, refining a node
// while its voxel spacing projects to more than the screen tolerance, nearer
// and larger errors first), with frustum culling and empty-space culling of
// nodes whose [min, max] is invisible under the transfer function (ch. 6
// "Empty-Space Skipping", ch. 50.2 "Empty Space Leaping").
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <utility>
#include <vector>

#include <volstream/brickstore/store.h>
#include <volstream/render/camera.h>
#include <volstream/render/geometry.h>
#include <volstream/render/render_settings.h>
#include <volstream/render/transfer_function.h>

namespace volstream::render {

struct SelectionSettings {
  /// Refine a node while one of its voxels projects to more than this many
  /// pixels (or its error exceeds errorBudget). 0 selects full resolution
  /// (level 0) everywhere visible.
  double lodTolerancePx = 1.0;
  /// Also refine a node while its stored maxError (store units) exceeds this,
  /// whatever its footprint (DESIGN.md: footprint > tolerance OR error >
  /// budget). Negative (the default) ignores stored errors; a NaN ("not
  /// measured") error never forces refinement.
  double errorBudget = -1.0;
  /// Cull nodes invisible under the transfer function (and mark drawn nodes
  /// whose own range is invisible as empty, so rays skip them whole).
  bool emptySpaceCulling = true;
  /// At most this many drawn (non-empty) nodes: the GPU cache's capacity. A node
  /// whose children would exceed it stays unrefined (Selection::budgetLimited).
  std::size_t maxBricks = std::numeric_limits<std::size_t>::max();
  /// Slice mode: only nodes this plane cuts are kept (the others count as
  /// culledFrustum).
  std::optional<SlicePlane> plane;
};

struct SelectedNode {
  brickstore::BrickKey key;
  /// Invisible under the transfer function: nothing to sample, rays skip it.
  bool empty = false;
  /// Screen-space size of one of its voxels, in pixels (its refinement
  /// priority and the load priority of its brick).
  double projectedVoxelPx = 0;
};

struct Selection {
  /// Disjoint nodes that together cover every part of the volume inside the
  /// view frustum that is not culled as empty at a coarser level.
  std::vector<SelectedNode> nodes;
  std::size_t drawn = 0;  ///< nodes that are not empty (the bricks wanted)
  std::uint64_t visited = 0, culledFrustum = 0, culledEmpty = 0;
  bool budgetLimited = false;
};

/// Precomputes, per octree node, the value range of its whole subtree (a
/// parent's low-pass filtered range can be narrower than its children's, so its
/// own [min, max] is not safe for culling them). Immutable after construction.
class LodSelector {
 public:
  explicit LodSelector(const brickstore::Store& store);

  /// `tf` must have a domain (bindToStore). Deterministic.
  Selection select(const CameraFrame& camera, const TransferFunction& tf,
                   const SelectionSettings& settings) const;

  /// World box of the node's footprint, clipped to the volume.
  Box3 nodeBox(const brickstore::BrickKey& key) const;
  /// [min, max] over the node and all its descendants.
  std::pair<float, float> subtreeRange(const brickstore::BrickKey& key) const;
  const brickstore::Store& store() const { return store_; }

 private:
  const brickstore::Store& store_;
  std::vector<std::pair<float, float>> subtree_;  // by linear index
};

}  // namespace volstream::render
