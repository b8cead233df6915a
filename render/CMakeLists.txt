# volstream::render — EGL context, GPU brick cache (atlas + page table), LOD
# selection and culling, the GLSL ray caster, transfer functions and the CPU
# reference renderer, PNG output. Uses brickstore, codec, EGL/GL, libpng, spdlog, fmt,
# nlohmann_json; never OpenImageIO or OpenVDB.

# Shaders and transfer-function presets are embedded at build time; each
# generated source depends on every file it embeds and on the script.
set(VS_RENDER_SHADERS
  ${CMAKE_CURRENT_SOURCE_DIR}/src/shaders/fullscreen.vert.glsl
  ${CMAKE_CURRENT_SOURCE_DIR}/src/shaders/raycast.glsl
  ${CMAKE_CURRENT_SOURCE_DIR}/src/shaders/raycast.frag.glsl
  ${CMAKE_CURRENT_SOURCE_DIR}/src/shaders/raycast.comp.glsl
  ${CMAKE_CURRENT_SOURCE_DIR}/src/shaders/vq_decode.comp.glsl
)
set(VS_RENDER_TF_PRESETS
  ${PROJECT_SOURCE_DIR}/config/tf/bone.json
  ${PROJECT_SOURCE_DIR}/config/tf/cloud.json
  ${PROJECT_SOURCE_DIR}/config/tf/grayscale.json
  ${PROJECT_SOURCE_DIR}/config/tf/shepp-logan.json
  ${PROJECT_SOURCE_DIR}/config/tf/vtk-mri.json
)
set(_vs_embed_script ${CMAKE_CURRENT_SOURCE_DIR}/cmake/embed_files.cmake)
set(_vs_shaders_cpp ${CMAKE_CURRENT_BINARY_DIR}/embedded_shaders.cpp)
set(_vs_presets_cpp ${CMAKE_CURRENT_BINARY_DIR}/embedded_tf_presets.cpp)
add_custom_command(
  OUTPUT ${_vs_shaders_cpp}
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${_vs_shaders_cpp} -DFUNCTION=shaders
          "-DINPUTS=${VS_RENDER_SHADERS}" -P ${_vs_embed_script}
  DEPENDS ${VS_RENDER_SHADERS} ${_vs_embed_script}
  COMMENT "Embedding GLSL shaders"
  VERBATIM)
add_custom_command(
  OUTPUT ${_vs_presets_cpp}
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${_vs_presets_cpp} -DFUNCTION=tfPresets
          "-DINPUTS=${VS_RENDER_TF_PRESETS}" -P ${_vs_embed_script}
  DEPENDS ${VS_RENDER_TF_PRESETS} ${_vs_embed_script}
  COMMENT "Embedding transfer-function presets"
  VERBATIM)

add_library(volstream_render
  src/adaptive_sampling.cpp
  src/brick_gradients.cpp
  src/brick_occupancy.cpp
  src/camera.cpp
  src/errc.cpp
  src/frame_renderer.cpp
  src/gl_context.cpp
  src/gl_program.cpp
  src/gpu_brick_cache.cpp
  src/image.cpp
  src/lod_selection.cpp
  src/page_table.cpp
  src/png.cpp
  src/preintegration.cpp
  src/reference_renderer.cpp
  src/render_settings.cpp
  src/renderer.cpp
  src/transfer_function.cpp
  src/vq_gpu_decoder.cpp
  ${_vs_shaders_cpp}
  ${_vs_presets_cpp}
)
add_library(volstream::render ALIAS volstream_render)
target_include_directories(volstream_render
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_compile_definitions(volstream_render PRIVATE GL_GLEXT_PROTOTYPES=1)
target_link_libraries(volstream_render
  PUBLIC volstream::brickstore volstream::codec
  PRIVATE volstream::options OpenGL::OpenGL OpenGL::EGL fmt::fmt spdlog::spdlog
          nlohmann_json::nlohmann_json Threads::Threads PNG::PNG)
