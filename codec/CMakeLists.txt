# volstream::codec — brick codecs (encode/decode one brick), error metrics. Uses zstd (and libzfp for the zfp codec, see below).
add_library(volstream_codec
  src/builtin_codecs.cpp
  src/errc.cpp
  src/metrics.cpp
  src/raw_codec.cpp
  src/registry.cpp
  src/vq_codec.cpp
  src/wavelet_codec.cpp
  src/wavelet_transform.cpp
  src/worker_pool.cpp
  src/zfp_codec.cpp
  src/zstd_codec.cpp
  src/zstd_frame.cpp
)
add_library(volstream::codec ALIAS volstream_codec)
target_include_directories(volstream_codec PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_compile_features(volstream_codec PUBLIC cxx_std_20)
# libzfp is the one dependency beyond zstd: issue 4 asks for ZFP as a codec of its
# own (measured beside the wavelet codec), so the "zstd only" rule of DESIGN.md
# is widened for it. It stays PRIVATE: no zfp type appears in a public header.
target_link_libraries(volstream_codec PRIVATE volstream::options zstd::libzstd_shared zfp::zfp)
# The wavelet codec's max_error guarantee rests on the decoder reproducing the
# encoder's binary32 arithmetic exactly (brickstore/FORMAT.md, "wavelet"): no
# fused multiply-add contraction, whatever the compiler's default. Its decode
# loops must vectorise: -fno-trapping-math lets compares become min/max (it
# changes no result), and GCC's -O2 cost model ("very cheap") vectorises almost
# nothing, so its dynamic model is asked for.
set_source_files_properties(src/wavelet_codec.cpp src/wavelet_transform.cpp PROPERTIES
  COMPILE_OPTIONS "-ffp-contract=off;-fno-trapping-math;$<$<CXX_COMPILER_ID:GNU>:-ftree-vectorize;-fvect-cost-model=dynamic>")
# The vq decoder must match the GPU decoder (render/src/shaders/vq_decode.comp.glsl,
# `precise` arithmetic) bit for bit: no fused multiply-add contraction here either.
set_source_files_properties(src/vq_codec.cpp PROPERTIES COMPILE_OPTIONS "-ffp-contract=off")
