// Files embedded into the library at build time by cmake/embed_files.cmake
// (GLSL shaders from src/shaders/, transfer-function presets from config/tf/).
#pragma once

#include <span>
#include <string_view>

namespace volstream::render::embedded {

struct EmbeddedFile {
  std::string_view name;  ///< file name without directory ("raycast.frag.glsl", "bone.json")
  std::string_view text;
};

std::span<const EmbeddedFile> shaders();
std::span<const EmbeddedFile> tfPresets();

}  // namespace volstream::render::embedded
