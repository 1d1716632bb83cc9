// SPDX-License-Identifier: Apache-2.0
#include "vitrail/model/atomic_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstring>
#include <random>
#include <sstream>

#include "vitrail/model/error.h"

namespace vitrail {

namespace {

std::string uniqueSuffix() {
  static std::atomic<unsigned> counter{0};
  std::random_device rd;
  std::ostringstream os;
  os << ::getpid() << '-' << counter++ << '-' << std::hex << rd();
  return os.str();
}

}  // namespace

AtomicFile::AtomicFile(const std::string& path, const char* op, const std::string& suffix) : path_(path), op_(op) {
  if (path.empty()) throw IoError(detail::concat(op, ": empty file name"));
  const auto slash = path.find_last_of('/');
  dir_ = slash == std::string::npos ? std::string(".") : (slash == 0 ? std::string("/") : path.substr(0, slash));
  const std::string base = slash == std::string::npos ? path : path.substr(slash + 1);
  if (base.empty()) throw IoError(detail::concat(op, ": '", path, "' names a directory, not a file"));
  struct stat st {};
  if (::stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode))
    throw IoError(detail::concat(op, ": '", path, "' is a directory"));
  // O_EXCL: concurrent writers never share a temporary. Mode 0666 lets the umask decide, as
  // for any newly created file.
  for (int attempt = 0; attempt < 16 && fd_ < 0; ++attempt) {
    tmp_ = (slash == std::string::npos ? std::string() : path.substr(0, slash + 1)) + "." + base + ".tmp-" +
           uniqueSuffix() + suffix;
    fd_ = ::open(tmp_.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (fd_ < 0 && errno != EEXIST) break;
  }
  if (fd_ < 0)
    throw IoError(detail::concat(op, ": cannot write '", path, "': cannot create a temporary file in '", dir_,
                                 "': ", std::strerror(errno)));
}

AtomicFile::~AtomicFile() {
  if (committed_) return;
  if (fd_ >= 0) ::close(fd_);
  ::unlink(tmp_.c_str());
}

void AtomicFile::writeAt(std::uint64_t offset, const void* data, std::size_t n) {
  require(fd_ >= 0, op_, ": '", path_, "' was already committed");
  const char* p = static_cast<const char*>(data);
  std::size_t done = 0;
  while (done < n) {
    const ssize_t r = ::pwrite(fd_, p + done, n - done, off_t(offset + done));
    if (r < 0) {
      if (errno == EINTR) continue;
      throw IoError(detail::concat(op_, ": writing '", path_, "' failed: ", std::strerror(errno)));
    }
    done += std::size_t(r);
  }
  end_ = std::max(end_, offset + n);
}

void AtomicFile::append(const void* data, std::size_t n) { writeAt(end_, data, n); }

void AtomicFile::commit() {
  require(fd_ >= 0, op_, ": '", path_, "' was already committed");
  auto fail = [&](const char* what, int err) {
    throw IoError(detail::concat(op_, ": writing '", path_, "' failed: ", what, ": ", std::strerror(err)));
  };
  // fsync before rename: otherwise a crash could leave the new name pointing at empty blocks.
  if (::fsync(fd_) != 0 && errno != EINVAL && errno != ENOTSUP) fail("fsync", errno);
  const int fd = fd_;
  fd_ = -1;
  if (::close(fd) != 0) fail("close", errno);
  if (::rename(tmp_.c_str(), path_.c_str()) != 0) fail("rename", errno);
  committed_ = true;
  // Make the rename itself durable; a file system that cannot fsync a directory is not an error.
  const int dfd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
}

void writeFileAtomically(const std::string& path, std::string_view bytes, const char* op) {
  AtomicFile file(path, op);
  file.append(bytes.data(), bytes.size());
  file.commit();
}

}  // namespace vitrail
