// What the CLI tests share: running a command line with stdout captured and
// stderr in a file of the test's directory.
#pragma once

#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <string>

#include "test_dir.h"

namespace volstream::testing {

struct RunResult {
  int status = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};

/// Runs `command` through the shell; stderr goes to dir/stderr.txt and is read back.
inline RunResult runCommand(const std::string& command, const TestDir& dir) {
  const std::string errFile = dir.file("stderr.txt");
  RunResult r;
  FILE* p = ::popen((command + " 2>" + errFile).c_str(), "r");
  if (!p) return r;
  std::array<char, 4096> buf{};
  std::size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) r.out.append(buf.data(), n);
  const int st = ::pclose(p);
  r.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  auto errBytes = readBytes(errFile);
  r.err.assign(reinterpret_cast<const char*>(errBytes.data()), errBytes.size());
  return r;
}

}  // namespace volstream::testing
