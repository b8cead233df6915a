# Tests: one GoogleTest binary per module, linking only that module and what it may
# use, so a layering violation fails to link. Benchmarks under bench/ (built, never
# run by ctest), libFuzzer targets under fuzz/ (a separate clang build, VS_FUZZ=ON).
include(GoogleTest)

if(VS_FUZZ)
  add_subdirectory(fuzz)
  return()
endif()

# Every test is its own ctest entry (one process each), except those matching
# BATCH (a gtest filter): they run in two processes (ctest entries NAME.batch.0
# and .1, gtest sharding), for parameterised suites of thousands of small cases
# whose process start-up (ASan's especially) costs more than the cases.
function(vs_add_test_binary name)
  cmake_parse_arguments(ARG "" "LABEL;BATCH" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} volstream::options GTest::gtest_main
                        GTest::gmock fmt::fmt)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/support)
  if(ARG_BATCH)
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 TEST_FILTER "-${ARG_BATCH}"
                         PROPERTIES LABELS ${ARG_LABEL})
    foreach(shard 0 1)
      add_test(NAME ${name}.batch.${shard}
               COMMAND ${name} --gtest_filter=${ARG_BATCH} --gtest_brief=1)
      set_tests_properties(${name}.batch.${shard} PROPERTIES LABELS ${ARG_LABEL}
                           ENVIRONMENT "GTEST_TOTAL_SHARDS=2;GTEST_SHARD_INDEX=${shard}")
    endforeach()
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${ARG_LABEL})
  endif()
endfunction()

if(VS_BUILD_TESTS)
  # The conformance suite: every codec x type x shape x hostile input (~1850 cases).
  vs_add_test_binary(codec_tests LABEL codec BATCH "AllBuiltins/*"
    SOURCES
      codec/codec_conformance_test.cpp
      codec/codec_registry_test.cpp
      codec/vq_codec_test.cpp
      codec/wavelet_codec_test.cpp
      codec/zfp_codec_test.cpp
    LIBS volstream::codec zfp::zfp)

  # The worker pool shared by the builder and trainers; its own binary so that
  # scripts/test can run it under ThreadSanitizer cheaply.
  vs_add_test_binary(worker_pool_tests LABEL codec
    SOURCES codec/worker_pool_test.cpp
    LIBS volstream::codec)

  # Codec bounds on real MRI data: needs brickstore's importers, so it is its own
  # binary (codec_tests link only what codec may use); skips without mricron-data.
  vs_add_test_binary(codec_realdata_tests LABEL codec
    SOURCES codec/codec_realdata_test.cpp
    LIBS volstream::codec volstream::brickstore)

  vs_add_test_binary(brickstore_tests LABEL brickstore
    SOURCES
      brickstore/atomic_file_test.cpp
      brickstore/brick_cache_test.cpp
      brickstore/builder_test.cpp
      brickstore/octree_layout_test.cpp
      brickstore/store_test.cpp
      brickstore/image_stack_importer_test.cpp
      brickstore/nifti_importer_test.cpp
      brickstore/phantom_test.cpp
      brickstore/raw_importer_test.cpp
      brickstore/store_io_test.cpp
      brickstore/vdb_importer_test.cpp
      brickstore/volume_source_test.cpp
      brickstore/volume_stats_test.cpp
      brickstore/vq_store_test.cpp
    LIBS volstream::brickstore volstream::formats OpenVDB::openvdb OpenImageIO::OpenImageIO
         ZLIB::ZLIB)
  # Private headers of brickstore (format parsers) are tested directly.
  target_include_directories(brickstore_tests PRIVATE ${PROJECT_SOURCE_DIR}/brickstore/src)

  # Stores read over HTTP from a real nginx the tests start on loopback (issue
  # 13); fails when nginx is not installed.
  vs_add_test_binary(http_tests LABEL brickstore
    SOURCES brickstore/http_source_test.cpp
    LIBS volstream::brickstore)

  # The wire protocol (server/PROTOCOL.md): links only the protocol library, so it
  # builds without EGL or Boost.
  vs_add_test_binary(protocol_tests LABEL protocol
    SOURCES protocol/protocol_test.cpp
    LIBS volstream::protocol)

  if(VS_BUILD_SERVER)
    vs_add_test_binary(cli_tests LABEL cli
      SOURCES cli/bench_report_test.cpp cli/build_kill_test.cpp cli/cli_test.cpp
              cli/formats_module_test.cpp cli/http_cli_test.cpp cli/nginx_proxy_test.cpp
              cli/serve_cli_test.cpp
      LIBS nlohmann_json::nlohmann_json PNG::PNG)
    add_dependencies(cli_tests volstream volstream-client volstream_formats)
    target_compile_definitions(cli_tests PRIVATE VS_CLI_PATH="$<TARGET_FILE:volstream>"
                                                 VS_CLIENT_PATH="$<TARGET_FILE:volstream-client>"
                                                 VS_RENDER_LIBRARY="$<TARGET_FILE:volstream_render>"
                                                 VS_SERVER_LIBRARY="$<TARGET_FILE:volstream_server>"
                                                 VS_FORMATS_MODULE="$<TARGET_FILE:volstream_formats>"
                                                 VS_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

    # The streaming server over real loopback sockets (render thread on llvmpipe).
    vs_add_test_binary(server_tests LABEL server
      SOURCES server/server_test.cpp server/http_store_test.cpp
      LIBS volstream::server volstream::render volstream::brickstore volstream::protocol
           Boost::headers PNG::PNG spdlog::spdlog)
    target_compile_definitions(server_tests PRIVATE VS_WEB_ROOT="${PROJECT_SOURCE_DIR}/client/web")

    # GL tests run on whatever EGL gives (llvmpipe without a GPU).
    vs_add_test_binary(render_tests LABEL render
      SOURCES
        render/adaptive_sampling_test.cpp
        render/brick_fault_test.cpp
        render/brick_gradients_test.cpp
        render/brick_occupancy_test.cpp
        render/camera_test.cpp
        render/frame_renderer_test.cpp
        render/gl_context_test.cpp
        render/hard_cases_test.cpp
        render/lod_selection_test.cpp
        render/page_table_test.cpp
        render/preintegration_test.cpp
        render/reference_renderer_test.cpp
        render/renderer_test.cpp
        render/sampling_test.cpp
        render/transfer_function_test.cpp
        render/vq_gpu_decode_test.cpp
      LIBS volstream::render volstream::brickstore volstream::codec OpenGL::OpenGL)
    # Private headers of render (shader building) are tested directly.
    target_include_directories(render_tests PRIVATE ${PROJECT_SOURCE_DIR}/render/src)
    target_compile_definitions(render_tests PRIVATE GL_GLEXT_PROTOTYPES=1)
  endif()
endif()

if(VS_BUILD_BENCH)
  add_subdirectory(bench)
endif()
