#include "vq_gpu_decoder.h"

#include <algorithm>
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
  if (jobBuffer_) glDeleteBuffers(1, &jobBuffer_);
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

void VqGpuDecoder::enqueue(codec::VoxelType type, const CompressedPool& pool,
                           std::uint32_t poolSlot, const VqCodebookBuffer& books,
                           GLuint atlasTexture, const std::array<std::uint32_t, 3>& origin,
                           const std::array<std::uint32_t, 3>& extent) {
  VS_CHECK(gpuDecodable(type));
  const codec::VqBodyLayout& lay = pool.layout(poolSlot);
  const std::array<std::uint32_t, 3> blocks{std::uint32_t(lay.nbx), std::uint32_t(lay.nby),
                                            std::uint32_t(lay.nbz)};
  if (!jobs_.empty() && (type != type_ || &pool != pool_ || &books != books_ ||
                         atlasTexture != texture_ || extent != extent_ || blocks != blocks_))
    flush();
  type_ = type;
  pool_ = &pool;
  books_ = &books;
  texture_ = atlasTexture;
  extent_ = extent;
  blocks_ = blocks;
  const std::uint32_t job[kJobWords] = {std::uint32_t(std::size_t(poolSlot) * pool.slotBytes() / 4),
                                        std::uint32_t(lay.meanWidth),
                                        std::uint32_t(lay.index8Width),
                                        std::uint32_t(lay.index64Width),
                                        std::uint32_t(lay.index8Offset),
                                        std::uint32_t(lay.index64Offset),
                                        origin[0],
                                        origin[1],
                                        origin[2],
                                        0,
                                        0,
                                        0};
  jobs_.insert(jobs_.end(), std::begin(job), std::end(job));
}

std::size_t VqGpuDecoder::flush() {
  const std::size_t count = pending();
  if (count == 0) return 0;
  const std::size_t bytes = jobs_.size() * sizeof(std::uint32_t);
  if (bytes > jobBufferBytes_) {
    if (jobBuffer_) glDeleteBuffers(1, &jobBuffer_);
    jobBufferBytes_ = std::max<std::size_t>(bytes, 2 * jobBufferBytes_);
    glCreateBuffers(1, &jobBuffer_);
    glNamedBufferStorage(jobBuffer_, GLsizeiptr(jobBufferBytes_), nullptr, GL_DYNAMIC_STORAGE_BIT);
  }
  glNamedBufferSubData(jobBuffer_, 0, GLsizeiptr(bytes), jobs_.data());
  const GLuint p = program(type_);
  glUseProgram(p);
  // Work groups of 8^3 voxels (2^3 blocks), `groupsZ` layers per brick.
  const GLuint groupsX = (blocks_[0] + 1) / 2, groupsY = (blocks_[1] + 1) / 2,
               groupsZ = (blocks_[2] + 1) / 2;
  glUniform3ui(glGetUniformLocation(p, "uBlocks"), blocks_[0], blocks_[1], blocks_[2]);
  glUniform1ui(glGetUniformLocation(p, "uCb64Offset"), books_->cb64Offset());
  glUniform3ui(glGetUniformLocation(p, "uExtent"), extent_[0], extent_[1], extent_[2]);
  glUniform1ui(glGetUniformLocation(p, "uGroupsZ"), groupsZ);
  const GLint firstJob = glGetUniformLocation(p, "uFirstJob");
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, pool_->buffer());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, books_->buffer());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 2, jobBuffer_);
  // A same-size integer view of the atlas's normalised format: the integer
  // written is the texel's bits (GL 4.5 "image format compatibility by size").
  const GLenum format = type_ == codec::VoxelType::kU8    ? GL_R8UI
                        : type_ == codec::VoxelType::kU16 ? GL_R16UI
                                                          : GL_R16I;
  glBindImageTexture(0, texture_, 0, GL_TRUE, 0, GL_WRITE_ONLY, format);
  // GL guarantees at least 65535 work groups along z.
  const std::size_t perDispatch = std::max<std::size_t>(1, 65535 / groupsZ);
  for (std::size_t first = 0; first < count; first += perDispatch) {
    const std::size_t n = std::min(perDispatch, count - first);
    glUniform1ui(firstJob, GLuint(first));
    glDispatchCompute(groupsX, groupsY, GLuint(n * groupsZ));
    ++dispatches_;
  }
  glMemoryBarrier(GL_TEXTURE_FETCH_BARRIER_BIT | GL_TEXTURE_UPDATE_BARRIER_BIT |
                  GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);
  glBindImageTexture(0, 0, 0, GL_FALSE, 0, GL_WRITE_ONLY, format);
  for (GLuint b = 0; b < 3; ++b) glBindBufferBase(GL_SHADER_STORAGE_BUFFER, b, 0);
  glUseProgram(0);
  jobs_.clear();
  return count;
}

}  // namespace volstream::render::detail
