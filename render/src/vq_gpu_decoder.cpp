#include "vq_gpu_decoder.h"

#include <cstring>

#include <fmt/format.h>

#include <volstream/codec/check.h>
#include <volstream/render/errc.h>

#include "gl_program.h"

namespace volstream::render::detail {

bool gpuDecodable(codec::VoxelType type) {
  return type == codec::VoxelType::kU8 || type == codec::VoxelType::kU16 ||
         type == codec::VoxelType::kI16;
}

VqCodebookBuffer::VqCodebookBuffer(const codec::VqCodebooks& books)
    : bytes_(4 * std::uint64_t(books.cb8.size() + books.cb64.size())),
      cb64Offset_(std::uint32_t(books.cb8.size())) {
  std::vector<float> floats(books.cb8.begin(), books.cb8.end());
  floats.insert(floats.end(), books.cb64.begin(), books.cb64.end());
  glCreateBuffers(1, &buffer_);
  glNamedBufferStorage(buffer_, GLsizeiptr(bytes_), floats.data(), 0);
}

VqCodebookBuffer::~VqCodebookBuffer() {
  if (buffer_) glDeleteBuffers(1, &buffer_);
}

CompressedPool::CompressedPool(std::size_t slotBytes, std::uint32_t slots, std::size_t subBlocks)
    : pages_(slots),
      slotBytes_(slotBytes),
      subBlocks_(subBlocks),
      layouts_(slots),
      ranges_(std::size_t(slots) * subBlocks, {0.0f, -1.0f}),
      variation_(std::size_t(slots) * subBlocks, 0.0f) {
  VS_CHECK_EQ(slotBytes % 4, 0u);
  VS_CHECK_GE(slotBytes, kPoolSlotHeaderBytes);
  glCreateBuffers(1, &buffer_);
  glNamedBufferStorage(buffer_, GLsizeiptr(bytes()), nullptr, GL_DYNAMIC_STORAGE_BIT);
}

CompressedPool::~CompressedPool() {
  if (buffer_) glDeleteBuffers(1, &buffer_);
}

std::size_t CompressedPool::upload(std::uint32_t slot, const codec::VqBrickArrays& arrays) {
  VS_CHECK_LT(slot, pages_.slotCount());
  const std::size_t bytes = kPoolSlotHeaderBytes + arrays.body.size();
  VS_CHECK_LE(bytes, slotBytes_);
  VS_CHECK_EQ(arrays.body.size() % 4, 0u);  // the arrays are padded to 4 bytes
  staging_.resize(bytes);
  const float header[4] = {arrays.base, arrays.step, arrays.lo, arrays.hi};
  std::memcpy(staging_.data(), header, kPoolSlotHeaderBytes);
  std::memcpy(staging_.data() + kPoolSlotHeaderBytes, arrays.body.data(), arrays.body.size());
  // GL orders this write after every earlier command, so a decode of the
  // slot's previous brick that is still queued reads the old bytes.
  glNamedBufferSubData(buffer_, GLintptr(std::size_t(slot) * slotBytes_), GLsizeiptr(bytes),
                       staging_.data());
  layouts_[slot] = arrays.layout;
  return bytes;
}

VqGpuDecoder::~VqGpuDecoder() {
  for (GLuint p : programs_)
    if (p) glDeleteProgram(p);
}

GLuint VqGpuDecoder::program(codec::VoxelType type) {
  VS_CHECK(gpuDecodable(type));
  const int index = type == codec::VoxelType::kU8 ? 0 : type == codec::VoxelType::kU16 ? 1 : 2;
  GLuint& p = programs_[std::size_t(index)];
  if (!p) {
    const std::string text = fmt::format("#version 450 core\n#define VS_VOXEL_TYPE {}\n#line 1\n{}",
                                         index, embeddedShader("vq_decode.comp.glsl"));
    p = buildProgram(fmt::format("vq decode ({})", codec::toString(type)),
                     {{"vq_decode.comp.glsl", GL_COMPUTE_SHADER, text}});
  }
  return p;
}

void VqGpuDecoder::decode(codec::VoxelType type, const CompressedPool& pool, std::uint32_t poolSlot,
                          const VqCodebookBuffer& books, GLuint atlasTexture,
                          const std::array<std::uint32_t, 3>& origin,
                          const std::array<std::uint32_t, 3>& extent) {
  const GLuint p = program(type);
  const codec::VqBodyLayout& lay = pool.layout(poolSlot);
  glUseProgram(p);
  glUniform1ui(glGetUniformLocation(p, "uSlotWord"),
               GLuint(std::size_t(poolSlot) * pool.slotBytes() / 4));
  glUniform3ui(glGetUniformLocation(p, "uBlocks"), lay.nbx, lay.nby, lay.nbz);
  glUniform3ui(glGetUniformLocation(p, "uWidths"), GLuint(lay.meanWidth), GLuint(lay.index8Width),
               GLuint(lay.index64Width));
  glUniform2ui(glGetUniformLocation(p, "uOffsets"), GLuint(lay.index8Offset),
               GLuint(lay.index64Offset));
  glUniform1ui(glGetUniformLocation(p, "uCb64Offset"), books.cb64Offset());
  glUniform3ui(glGetUniformLocation(p, "uExtent"), extent[0], extent[1], extent[2]);
  glUniform3i(glGetUniformLocation(p, "uOrigin"), GLint(origin[0]), GLint(origin[1]),
              GLint(origin[2]));
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, pool.buffer());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, books.buffer());
  // A same-size integer view of the atlas's normalised format: the integer
  // written is the texel's bits (GL 4.5 "image format compatibility by size").
  const GLenum format = type == codec::VoxelType::kU8    ? GL_R8UI
                        : type == codec::VoxelType::kU16 ? GL_R16UI
                                                         : GL_R16I;
  glBindImageTexture(0, atlasTexture, 0, GL_TRUE, 0, GL_WRITE_ONLY, format);
  // Work groups of 8^3 voxels (vq_decode.comp.glsl).
  glDispatchCompute((lay.nbx + 1) / 2, (lay.nby + 1) / 2, (lay.nbz + 1) / 2);
  glMemoryBarrier(GL_TEXTURE_FETCH_BARRIER_BIT | GL_TEXTURE_UPDATE_BARRIER_BIT |
                  GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);
  glBindImageTexture(0, 0, 0, GL_FALSE, 0, GL_WRITE_ONLY, format);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, 0);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, 0);
  glUseProgram(0);
}

}  // namespace volstream::render::detail
