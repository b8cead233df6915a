// Whole-store operations built on Store: reassembling a region of a level, and
// verifying every brick.
#pragma once

#include <cstdint>
#include <functional>
#include <optional>
#include <span>
#include <string>

#include <volstream/brickstore/store.h>

namespace volstream::brickstore {

/// Reassembles the half-open `box` of level `level` from the interiors of the
/// bricks that cover it, calling fn(z0, count, voxels) for consecutive runs of
/// at most B slices (x fastest, box-relative z0), so memory stays at one brick row.
/// Throws Error(kInvalidArgument) for a box outside the level, and
/// Error(<the brick's error>) naming the brick when one fails to read or decode.
void readRegion(const Store& store, const codec::CodecRegistry& codecs, int level,
                const VoxelBox& box,
                const std::function<void(std::uint64_t z0, std::uint64_t count,
                                         std::span<const std::byte> voxels)>& fn);

struct VerifyReport {
  std::uint64_t bricksChecked = 0;
  std::uint64_t bytesChecked = 0;
  /// The first brick that failed, and why ("L0(1,2,3): checksum mismatch").
  std::optional<std::string> firstFailure;
  std::uint64_t failures = 0;
};

/// Reads every stored brick, verifies its checksum and decodes it with its codec;
/// checks the decoded range against the entry's min/max. Structural checks were
/// done by Store::open. progress(done, total) counts bricks.
VerifyReport verifyStore(const Store& store, const codec::CodecRegistry& codecs,
                         const std::function<void(std::uint64_t, std::uint64_t)>& progress = {});

}  // namespace volstream::brickstore
