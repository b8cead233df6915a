#include <volstream/brickstore/atomic_file.h>

#include <sys/resource.h>

#include <csignal>
#include <filesystem>

#include <gtest/gtest.h>

#include <volstream/brickstore/errc.h>

#include "test_dir.h"

namespace volstream::brickstore {
namespace {

std::vector<std::byte> bytesOf(const std::string& s) {
  auto b = std::as_bytes(std::span(s.data(), s.size()));
  return {b.begin(), b.end()};
}

TEST(AtomicFileWriter, FileAppearsOnlyAtCommit) {
  testing::TestDir dir;
  const std::string path = dir.file("out.bin");
  AtomicFileWriter w(path);
  w.write(bytesOf("hello "));
  w.write(bytesOf("world"));
  w.writeAt(0, bytesOf("H"));
  EXPECT_FALSE(std::filesystem::exists(path));
  EXPECT_TRUE(std::filesystem::exists(w.tempPath()));
  w.commit();
  EXPECT_EQ(testing::readBytes(path), bytesOf("Hello world"));
  EXPECT_FALSE(std::filesystem::exists(w.tempPath()));
}

TEST(AtomicFileWriter, AbandonedWriteLeavesTheOldFileUntouched) {
  testing::TestDir dir;
  const std::string path = dir.file("store.vbs");
  testing::writeBytes(path, bytesOf("good old store"));
  std::string temp;
  {
    AtomicFileWriter w(path);
    temp = w.tempPath();
    w.write(bytesOf("half a new sto"));
  }  // destroyed without commit, as when a build fails
  EXPECT_EQ(testing::readBytes(path), bytesOf("good old store"));
  EXPECT_FALSE(std::filesystem::exists(temp));
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()), {}), 1);
}

TEST(AtomicFileWriter, UnwritableDirectoryIsAnIoErrorNamingThePath) {
  try {
    AtomicFileWriter w("/nonexistent-dir-for-volstream/out.vbs");
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_EQ(e.errc(), Errc::kIo);
    EXPECT_NE(std::string(e.what()).find("/nonexistent-dir-for-volstream/out.vbs: cannot create"),
              std::string::npos)
        << e.what();
  }
}

TEST(AtomicFileWriter, FailedWriteIsAnIoErrorAndLeavesNoFile) {
  // A file-size limit makes write(2) fail (EFBIG) the way a full disk does
  // (ENOSPC), without needing a small filesystem.
  testing::TestDir dir;
  const std::string path = dir.file("big.vbs");
  rlimit old{};
  ASSERT_EQ(::getrlimit(RLIMIT_FSIZE, &old), 0);
  auto oldHandler = std::signal(SIGXFSZ, SIG_IGN);
  rlimit small = old;
  small.rlim_cur = 4096;
  ASSERT_EQ(::setrlimit(RLIMIT_FSIZE, &small), 0);
  std::string message;
  {
    AtomicFileWriter w(path);
    try {
      w.write(std::vector<std::byte>(8192));
    } catch (const Error& e) {
      EXPECT_EQ(e.errc(), Errc::kIo);
      message = e.what();
    }
  }
  ::setrlimit(RLIMIT_FSIZE, &old);
  std::signal(SIGXFSZ, oldHandler);
  EXPECT_NE(message.find("big.vbs: write failed at byte"), std::string::npos) << message;
  EXPECT_FALSE(std::filesystem::exists(path));
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()), {}), 0);
}

}  // namespace
}  // namespace volstream::brickstore
