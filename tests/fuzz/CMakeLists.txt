# libFuzzer targets (clang, ASan+UBSan). Each states one property in its header
# comment. ctest runs each for VS_FUZZ_SECONDS from its seed corpus; run longer
# by hand: ./build-fuzz/tests/fuzz/NAME -max_total_time=600 tests/fuzz/corpus/NAME
set(VS_FUZZ_SECONDS 15 CACHE STRING "Seconds each fuzz target runs under ctest")

function(vs_add_fuzz_target name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} volstream::options)
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/brickstore/src
                             ${CMAKE_CURRENT_SOURCE_DIR})
  set(corpus ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  set(work ${CMAKE_CURRENT_BINARY_DIR}/corpus-${name})
  # Work on a copy of the seed corpus so runs never write into the source tree.
  add_test(NAME fuzz.${name}
           COMMAND ${CMAKE_COMMAND} -E env ASAN_OPTIONS=detect_leaks=1
                   UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1
                   sh -c "rm -rf '${work}' && mkdir -p '${work}' && (cp -r '${corpus}'/. '${work}'/ 2>/dev/null || true) && exec '$<TARGET_FILE:${name}>' -max_total_time=${VS_FUZZ_SECONDS} -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 '${work}'")
  set_tests_properties(fuzz.${name} PROPERTIES LABELS fuzz TIMEOUT 300)
endfunction()

vs_add_fuzz_target(nifti_header_fuzz SOURCES nifti_header_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(sidecar_header_fuzz SOURCES sidecar_header_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(codec_decode_fuzz SOURCES codec_decode_fuzz.cpp LIBS volstream::codec)
vs_add_fuzz_target(store_open_fuzz SOURCES store_open_fuzz.cpp LIBS volstream::brickstore)
vs_add_fuzz_target(protocol_parse_fuzz SOURCES protocol_parse_fuzz.cpp LIBS volstream::protocol)
