// Per-thread zstd contexts shared by the codecs that use zstd (zstd, wavelet,
// vq). Contexts are costly to create (hundreds of KiB) and not thread-safe,
// while a Codec must stay immutable so that any number of threads can share it
// (codec.h): so each thread keeps one of each, made on first use.
#pragma once

#include <zstd.h>

#include <memory>
#include <new>

namespace volstream::codec::detail {

struct CCtxDeleter {
  void operator()(ZSTD_CCtx* c) const { ZSTD_freeCCtx(c); }
};
struct DCtxDeleter {
  void operator()(ZSTD_DCtx* c) const { ZSTD_freeDCtx(c); }
};

/// This thread's compression context; parameters are reset by each caller.
inline ZSTD_CCtx* threadCCtx() {
  thread_local std::unique_ptr<ZSTD_CCtx, CCtxDeleter> ctx;
  if (!ctx) ctx.reset(ZSTD_createCCtx());
  if (!ctx) throw std::bad_alloc();
  return ctx.get();
}

/// This thread's decompression context.
inline ZSTD_DCtx* threadDCtx() {
  thread_local std::unique_ptr<ZSTD_DCtx, DCtxDeleter> ctx;
  if (!ctx) ctx.reset(ZSTD_createDCtx());
  if (!ctx) throw std::bad_alloc();
  return ctx.get();
}

}  // namespace volstream::codec::detail
