// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief The one way the library replaces a file: write a unique temporary beside it, fsync,
/// rename over it, fsync the directory.
///
/// Readers see the old file or the new one, never a torn one, even if the process is killed
/// (SIGKILL included) or the machine loses power mid-write: fsync before the rename keeps the
/// new name from pointing at blocks that never reached the disk. The temporary is hidden
/// (`.<name>.tmp-<pid>-<n>-<random><suffix>`), in the same directory (a rename never crosses
/// file systems), created with O_EXCL (concurrent writers, processes or threads, never share
/// one) and removed when the file is abandoned. LTM and dictionary files (through OpenEXR's
/// stream), images, manifests and the scratch tiles of tiled recovery all write through it.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace vitrail {

/// A file being written under a temporary name, renamed over `path` by `commit()`.
class AtomicFile {
 public:
  /// `op` names the operation in error messages. `suffix` ends the temporary's name (an image
  /// writer that picks the format by extension needs it).
  /// \throw IoError if `path` names a directory or its directory cannot take the temporary.
  AtomicFile(const std::string& path, const char* op, const std::string& suffix = "");
  ~AtomicFile();  ///< removes the temporary unless committed
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  const std::string& path() const { return path_; }
  /// Where the bytes go until `commit()`; a library that opens files by name may write there.
  const std::string& temporary() const { return tmp_; }
  int fd() const { return fd_; }

  /// Writes `n` bytes at `offset` of the temporary (retrying short writes).
  /// \throw IoError naming the file.
  void writeAt(std::uint64_t offset, const void* data, std::size_t n);
  /// Appends `n` bytes after the last `append`.
  void append(const void* data, std::size_t n);

  /// fsync, close, rename over `path`, fsync the directory.
  /// \throw IoError naming the step that failed (the temporary is then removed).
  void commit();

 private:
  std::string path_, tmp_, dir_;
  const char* op_;
  int fd_ = -1;
  std::uint64_t end_ = 0;
  bool committed_ = false;
};

/// Replaces `path` with `bytes` atomically (see AtomicFile). \throw IoError naming the file.
void writeFileAtomically(const std::string& path, std::string_view bytes, const char* op);

}  // namespace vitrail
