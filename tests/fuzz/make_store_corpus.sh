#!/usr/bin/env bash
# Writes the seed corpus of the store fuzz targets: one tiny real store per
# codec (a few KB each), built with the volstream CLI.
# Usage: tests/fuzz/make_store_corpus.sh [VOLSTREAM_BINARY]   (default build/server/volstream)
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cli=${1:-$root/build/server/volstream}
out=$root/tests/fuzz/corpus/store_open_fuzz
mkdir -p "$out"
build() {  # NAME PHANTOM CODEC [ARGS...]
  local name=$1 spec=$2 codec=$3
  shift 3
  "$cli" build -q --threads 1 --brick 4 --apron 1 --codec "$codec" "$@" -o "$out/$name.vbs" "$spec"
}
build raw_u8_12     phantom:shepp-logan:12x10x8:u8   raw
build zstd_u16_12   phantom:cloud:12x12x12:u16       zstd
build wavelet_f32_9 phantom:marschner-lobb:9x9x9:f32 wavelet --param entropy=octree
build wavelet_zstd_u16_9 phantom:shepp-logan:9x9x9:u16 wavelet
build zfp_f32_8     phantom:shepp-logan:8x8x8:f32    zfp
build vq_u8_8       phantom:shepp-logan:8x8x8:u8     vq --codebook 256
build zstd_i16_1x1x5 phantom:shepp-logan:1x1x5:i16  zstd
# Payloads that code only the interior (wavelet and zfp above do by default).
build rebuilt_zstd_u8_12 phantom:shepp-logan:12x10x8:u8 zstd --apron-coding rebuilt
build stored_wavelet_f32_9 phantom:marschner-lobb:9x9x9:f32 wavelet --param entropy=octree --apron-coding stored
# Version 2 (no apron coding), which readers still accept.
build v2_zstd_u16_12 phantom:cloud:12x12x12:u16      zstd --format-version 2
# Version 1 (dense index), which readers still accept.
build v1_raw_u8_12   phantom:shepp-logan:12x10x8:u8   raw --format-version 1
build v1_zstd_u16_12 phantom:cloud:12x12x12:u16       zstd --format-version 1
build v1_vq_u8_8     phantom:shepp-logan:8x8x8:u8     vq --codebook 256 --format-version 1
ls -l "$out"
