#include <volstream/brickstore/atomic_file.h>

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <filesystem>

#include <fmt/format.h>

#include <volstream/brickstore/errc.h>
#include <volstream/codec/check.h>

namespace volstream::brickstore {
namespace {

std::atomic<unsigned> gTempCounter{0};

void writeAll(WritableFile& file, const std::string& path, std::uint64_t offset,
              std::span<const std::byte> bytes) {
  std::size_t done = 0;
  while (done < bytes.size()) {
    const IoResult r = file.writeSome(offset + done, bytes.subspan(done));
    done += std::min(r.bytes, bytes.size() - done);
    if (r.error && r.error != std::errc::interrupted)
      throw Error(Errc::kIo, fmt::format("{}: write failed at byte {}: {}", path, offset + done,
                                         r.error.message()));
    if (!r.error && r.bytes == 0)
      throw Error(Errc::kIo,
                  fmt::format("{}: write failed at byte {}: no progress", path, offset + done));
  }
}

}  // namespace

AtomicFileWriter::AtomicFileWriter(const std::string& path, FileSystem& fs) : path_(path), fs_(fs) {
  const std::filesystem::path p(path);
  const std::filesystem::path dir = p.has_parent_path() ? p.parent_path() : ".";
  tempPath_ = (dir / fmt::format(".{}.tmp-{}-{}", p.filename().string(), ::getpid(),
                                 gTempCounter.fetch_add(1)))
                  .string();
  std::error_code ec;
  file_ = fs_.create(tempPath_, ec);
  if (!file_)
    throw Error(Errc::kIo, fmt::format("{}: cannot create output: {}", path, ec.message()));
}

AtomicFileWriter::~AtomicFileWriter() {
  file_.reset();  // closes it if commit() did not
  if (!committed_) (void)fs_.remove(tempPath_);
}

void AtomicFileWriter::write(std::span<const std::byte> bytes) {
  VS_CHECK(file_ != nullptr);
  writeAll(*file_, path_, size_, bytes);
  size_ += bytes.size();
}

void AtomicFileWriter::writeAt(std::uint64_t offset, std::span<const std::byte> bytes) {
  VS_CHECK(file_ != nullptr);
  writeAll(*file_, path_, offset, bytes);
  if (offset + bytes.size() > size_) size_ = offset + bytes.size();
}

void AtomicFileWriter::commit() {
  if (committed_) return;
  VS_CHECK(file_ != nullptr);
  // Any failure before the rename leaves `path` as it was; the destructor
  // removes the temporary.
  if (const std::error_code ec = file_->sync())
    throw Error(Errc::kIo, fmt::format("{}: fsync failed: {}", path_, ec.message()));
  const std::error_code closed = file_->close();
  file_.reset();
  if (closed) throw Error(Errc::kIo, fmt::format("{}: close failed: {}", path_, closed.message()));
  if (const std::error_code ec = fs_.rename(tempPath_, path_))
    throw Error(Errc::kIo,
                fmt::format("{}: cannot rename {} into place: {}", path_, tempPath_, ec.message()));
  committed_ = true;
  // Make the rename itself durable. The new file is already complete and in
  // place, so a failure here is not an error of the write.
  const std::filesystem::path p(path_);
  (void)fs_.syncDirectory(p.has_parent_path() ? p.parent_path().string() : ".");
}

}  // namespace volstream::brickstore
