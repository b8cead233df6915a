# volstream::render — EGL context, GPU brick cache, LOD selection, culling, ray caster,
# CPU reference renderer, transfer functions. (Implementation arrives with the renderer issue.)
add_library(volstream_render INTERFACE)
add_library(volstream::render ALIAS volstream_render)
target_include_directories(volstream_render INTERFACE
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
target_link_libraries(volstream_render INTERFACE volstream::brickstore volstream::codec)
