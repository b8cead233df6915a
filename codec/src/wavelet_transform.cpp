// CDF 9/7 lifting kernels of the wavelet codec (course notes ch. 48.1; lifting
// factorisation of Daubechies & Sweldens, JPEG 2000 Annex F.3.8.2). Each kernel
// works on n rows of w lanes and is vectorised across the lanes; an AVX2 clone
// is picked at load time where the CPU has it. Both clones perform the same
// binary32 operations in the same order per lane (no fused multiply-add: the
// file is compiled with -ffp-contract=off), so they give identical bits, which
// the codec's max_error guarantee needs (brickstore/FORMAT.md, "wavelet").
#include "wavelet_transform.h"

// Clones resolve through an ifunc at load time, which sanitizer runtimes do not
// expect; sanitized builds use the default code only.
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
#define VS_WAVELET_SANITIZED 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer) || __has_feature(thread_sanitizer) || \
    __has_feature(memory_sanitizer)
#define VS_WAVELET_SANITIZED 1
#endif
#endif
#if defined(__x86_64__) && defined(__ELF__) && !defined(VS_WAVELET_SANITIZED)
#define VS_WAVELET_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define VS_WAVELET_CLONES
#endif

namespace volstream::codec::detail {

VS_WAVELET_CLONES void forward97Rows(float* buf, int n, int w) {
  liftRows(buf, n, w, 1, [](float d, float a, float b) { return d + kLiftAlpha * (a + b); });
  liftRows(buf, n, w, 0, [](float s, float a, float b) { return s + kLiftBeta * (a + b); });
  liftRows(buf, n, w, 1, [](float d, float a, float b) { return d + kLiftGamma * (a + b); });
  liftRows(buf, n, w, 0, [](float s, float a, float b) { return s + kLiftDelta * (a + b); });
}

VS_WAVELET_CLONES void inverse97Rows(float* buf, int n, int w) {
  liftRows(buf, n, w, 0, [](float s, float a, float b) { return s - kLiftDelta * (a + b); });
  liftRows(buf, n, w, 1, [](float d, float a, float b) { return d - kLiftGamma * (a + b); });
  liftRows(buf, n, w, 0, [](float s, float a, float b) { return s - kLiftBeta * (a + b); });
  liftRows(buf, n, w, 1, [](float d, float a, float b) { return d - kLiftAlpha * (a + b); });
}

// Lines along x are contiguous, so they are lifted in place of the transposed
// tiles the other axes use: the low half S and the high half D of a packed line
// sit in two short arrays with their symmetric-extension neighbours appended
// (S[h] mirrors S[h - 1]; D[k + 1] holds d[k], D[0] mirrors d[0] and D[hd + 1]
// mirrors d[hd - 1]), which turns each lifting step into one vector loop. Each
// sample sees exactly the operations liftRows applies, so the bits agree.

VS_WAVELET_CLONES void inverse97Line(float* line, int n, float* tmp) {
  const int h = (n + 1) / 2, hd = n / 2;
  float* __restrict s = tmp;
  float* __restrict d = tmp + h + 1;
  for (int i = 0; i < h; ++i) s[i] = line[i];
  for (int i = 0; i < hd; ++i) d[i + 1] = line[h + i];
  d[0] = d[1];
  d[hd + 1] = d[hd];
  for (int i = 0; i < h; ++i) s[i] = s[i] - kLiftDelta * (d[i] + d[i + 1]);
  s[h] = s[h - 1];
  for (int i = 0; i < hd; ++i) d[i + 1] = d[i + 1] - kLiftGamma * (s[i] + s[i + 1]);
  d[0] = d[1];
  d[hd + 1] = d[hd];
  for (int i = 0; i < h; ++i) s[i] = s[i] - kLiftBeta * (d[i] + d[i + 1]);
  s[h] = s[h - 1];
  for (int i = 0; i < hd; ++i) d[i + 1] = d[i + 1] - kLiftAlpha * (s[i] + s[i + 1]);
  for (int i = 0; i < hd; ++i) {
    line[2 * i] = s[i];
    line[2 * i + 1] = d[i + 1];
  }
  if (h > hd) line[n - 1] = s[h - 1];
}

VS_WAVELET_CLONES void forward97Line(float* line, int n, float* tmp) {
  const int h = (n + 1) / 2, hd = n / 2;
  float* __restrict s = tmp;
  float* __restrict d = tmp + h + 1;
  for (int i = 0; i < hd; ++i) {
    s[i] = line[2 * i];
    d[i + 1] = line[2 * i + 1];
  }
  if (h > hd) s[h - 1] = line[n - 1];
  s[h] = s[h - 1];
  for (int i = 0; i < hd; ++i) d[i + 1] = d[i + 1] + kLiftAlpha * (s[i] + s[i + 1]);
  d[0] = d[1];
  d[hd + 1] = d[hd];
  for (int i = 0; i < h; ++i) s[i] = s[i] + kLiftBeta * (d[i] + d[i + 1]);
  s[h] = s[h - 1];
  for (int i = 0; i < hd; ++i) d[i + 1] = d[i + 1] + kLiftGamma * (s[i] + s[i + 1]);
  d[0] = d[1];
  d[hd + 1] = d[hd];
  for (int i = 0; i < h; ++i) s[i] = s[i] + kLiftDelta * (d[i] + d[i + 1]);
  for (int i = 0; i < h; ++i) line[i] = s[i];
  for (int i = 0; i < hd; ++i) line[h + i] = d[i + 1];
}

}  // namespace volstream::codec::detail
