#include "zstd_frame.h"

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <new>
#include <stdexcept>
#include <string>
#include <utility>

#include <zstd.h>
#include <zstd_errors.h>

#include <volstream/codec/check.h>
#include <volstream/codec/errc.h>

#include "zstd_context.h"

namespace volstream::codec::detail {
namespace {

/// Magic_Number 0xFD2FB528 as it appears on disk (RFC 8878 section 3.1.1).
constexpr std::uint8_t kFrameMagic[4] = {0x28, 0xB5, 0x2F, 0xFD};

}  // namespace

void compressFrame(std::span<const std::byte> content, int level, std::vector<std::byte>& out,
                   std::string_view codec) {
  const std::size_t start = out.size();
  out.resize(start + ZSTD_compressBound(content.size()));
  ZSTD_CCtx* cctx = threadCCtx();
  ZSTD_CCtx_reset(cctx, ZSTD_reset_session_and_parameters);
  // The decoder needs the content size to check it before decoding; a checksum
  // would duplicate the store's per-brick checksum; no dictionary is used;
  // single-threaded compression is what makes the output deterministic. The
  // caller range-checks the level, so zstd refusing a parameter is a bug.
  for (auto [param, value] :
       {std::pair{ZSTD_c_compressionLevel, level}, std::pair{ZSTD_c_contentSizeFlag, 1},
        std::pair{ZSTD_c_checksumFlag, 0}, std::pair{ZSTD_c_dictIDFlag, 0},
        std::pair{ZSTD_c_nbWorkers, 0}})
    VS_CHECK(!ZSTD_isError(ZSTD_CCtx_setParameter(cctx, param, value)));
  const std::size_t written =
      ZSTD_compress2(cctx, out.data() + start, out.size() - start, content.data(), content.size());
  if (ZSTD_isError(written)) {
    out.resize(start);
    // The destination is ZSTD_compressBound() bytes, so only allocation can fail.
    if (ZSTD_getErrorCode(written) == ZSTD_error_memory_allocation) throw std::bad_alloc();
    throw std::runtime_error(std::string(codec) +
                             ": zstd compression failed: " + ZSTD_getErrorName(written));
  }
  out.resize(start + written);
}

std::error_code decompressFrame(std::span<const std::byte> frame, std::span<std::byte> out) {
  // Only a zstd frame is accepted: zstd itself would also skip "skippable"
  // frames, which have no place in a brick.
  const std::size_t magicBytes = std::min<std::size_t>(frame.size(), sizeof kFrameMagic);
  for (std::size_t i = 0; i < magicBytes; ++i)
    if (std::to_integer<std::uint8_t>(frame[i]) != kFrameMagic[i]) return Errc::kCorruptEntropy;
  if (frame.size() < sizeof kFrameMagic) return Errc::kTruncatedPayload;

  // Walks the frame and block headers without decoding or allocating.
  const std::size_t frameSize = ZSTD_findFrameCompressedSize(frame.data(), frame.size());
  if (ZSTD_isError(frameSize))
    return ZSTD_getErrorCode(frameSize) == ZSTD_error_srcSize_wrong ? Errc::kTruncatedPayload
                                                                    : Errc::kCorruptEntropy;
  if (frameSize != frame.size()) return Errc::kTrailingBytes;

  // The content size is checked before anything is decoded, so a hostile frame
  // can neither make us allocate nor overrun `out`.
  const unsigned long long contentSize = ZSTD_getFrameContentSize(frame.data(), frame.size());
  if (contentSize == ZSTD_CONTENTSIZE_ERROR) return Errc::kCorruptEntropy;
  if (contentSize == ZSTD_CONTENTSIZE_UNKNOWN) return Errc::kLimitExceeded;
  if (contentSize != out.size()) return Errc::kSizeMismatch;

  const std::size_t decoded =
      ZSTD_decompressDCtx(threadDCtx(), out.data(), out.size(), frame.data(), frame.size());
  if (ZSTD_isError(decoded)) {
    if (ZSTD_getErrorCode(decoded) == ZSTD_error_memory_allocation) throw std::bad_alloc();
    return Errc::kCorruptEntropy;
  }
  // zstd verifies the declared content size itself (blocks that disagree with
  // it fail above); this keeps "success fills all of `out`" independent of that.
  if (decoded != out.size()) return Errc::kCorruptEntropy;
  return {};
}

}  // namespace volstream::codec::detail
