# libFuzzer targets (clang, ASan+UBSan). Each states one property in its header
# comment. ctest runs each for VS_FUZZ_SECONDS from its seed corpus and replays
# every input under regressions/NAME (crashes kept by scripts/fuzz-long); run
# longer with scripts/fuzz-long [SECONDS].
set(VS_FUZZ_SECONDS 15 CACHE STRING "Seconds each fuzz target runs under ctest")

# A fuzzing build, as zstd and OpenSSL do it: the store reader ignores checksum
# mismatches (brickstore/src/store_format.h checksumMatches), so that mutated
# inputs get past the hashes to the structures behind them. Only this build
# (VS_FUZZ=ON, its own build directory) defines it.
target_compile_definitions(volstream_brickstore PRIVATE FUZZING_BUILD_MODE_UNSAFE_FOR_PRODUCTION)

function(vs_add_fuzz_target name)
  cmake_parse_arguments(ARG "" "CORPUS" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} volstream::options)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/brickstore/src
                             ${PROJECT_SOURCE_DIR}/brickstore/formats ${CMAKE_CURRENT_SOURCE_DIR})
  # The seed corpus: corpus/NAME, or another target's (CORPUS NAME2).
  if(NOT ARG_CORPUS)
    set(ARG_CORPUS ${name})
  endif()
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${ARG_CORPUS})
  set(work ${CMAKE_CURRENT_BINARY_DIR}/corpus-${name})
  # Work on a copy of the seed corpus so runs never write into the source tree.
  add_test(NAME fuzz.${name}
           COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=1
                   UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1
                   sh -c "rm -rf '${work}' && mkdir -p '${work}' && (cp -r '${corpus}'/. '${work}'/ 2>/dev/null || true) && exec '$<TARGET_FILE:${name}>' -max_total_time=${VS_FUZZ_SECONDS} -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 '${work}'")
  set_tests_properties(fuzz.${name} PROPERTIES LABELS fuzz TIMEOUT 300)
  # Crashes found before (regressions/NAME/*) run once each, every time.
  set(regressions ${CMAKE_CURRENT_SOURCE_DIR}/regressions/${name})
  file(GLOB cases ${regressions}/*)
  if(cases)
    add_test(NAME fuzz.${name}.regressions
             COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=1
                     UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1
                     $<TARGET_FILE:${name}> -rss_limit_mb=2048 -timeout=10 ${cases})
    set_tests_properties(fuzz.${name}.regressions PROPERTIES LABELS fuzz TIMEOUT 300)
  endif()
endfunction()

vs_add_fuzz_target(nifti_header_fuzz SOURCES nifti_header_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(sidecar_header_fuzz SOURCES sidecar_header_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(codec_decode_fuzz SOURCES codec_decode_fuzz.cpp LIBS volstream::codec)
vs_add_fuzz_target(store_open_fuzz SOURCES store_open_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(store_read_fuzz SOURCES store_read_fuzz.cpp LIBS volstream::brickstore
                   CORPUS store_open_fuzz)
vs_add_fuzz_target(vdb_header_fuzz SOURCES vdb_header_fuzz.cpp LIBS volstream::formats)
vs_add_fuzz_target(phantom_spec_fuzz SOURCES phantom_spec_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(protocol_parse_fuzz SOURCES protocol_parse_fuzz.cpp LIBS volstream::protocol)
