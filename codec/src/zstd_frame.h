// The zstd frame rules shared by every codec that stores a zstd frame (zstd,
// vq, wavelet): one deterministic compressor and one checked decompressor
// beside the per-thread contexts (zstd_context.h), so that the three formats
// accept exactly the same frames and report each defect with the same error.
// The rules and their error codes: brickstore/FORMAT.md, "Brick payloads",
// "zstd frames".
#pragma once

#include <cstddef>
#include <span>
#include <string_view>
#include <system_error>
#include <vector>

namespace volstream::codec::detail {

/// Appends one zstd frame holding `content` to `out`: compression level
/// `level` (1..19), single-threaded, Frame_Content_Size written, no checksum,
/// no dictionary id. Deterministic for a given zstd version. `codec` names the
/// caller in the message of the std::runtime_error thrown if zstd fails for
/// any reason but memory (which throws std::bad_alloc); neither can happen
/// for valid levels.
void compressFrame(std::span<const std::byte> content, int level, std::vector<std::byte>& out,
                   std::string_view codec);

/// Checks that `frame` is exactly one zstd frame whose declared content size is
/// `out.size()` and decodes it into `out`. Nothing is written to `out` and
/// nothing is allocated before the size is checked. Returns, for the first
/// failing check (FORMAT.md "zstd frames"): kCorruptEntropy for a wrong magic
/// number, kTruncatedPayload for a frame cut short (fewer than 4 bytes, or a
/// walk of its block headers that runs past the end), kCorruptEntropy for an
/// invalid frame or block header, kTrailingBytes for bytes after the frame,
/// kLimitExceeded when the content size is absent, kSizeMismatch when it
/// differs from `out.size()`, kCorruptEntropy when decoding fails. Throws
/// std::bad_alloc only if zstd cannot allocate its context.
std::error_code decompressFrame(std::span<const std::byte> frame, std::span<std::byte> out);

}  // namespace volstream::codec::detail
