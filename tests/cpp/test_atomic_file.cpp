// SPDX-License-Identifier: Apache-2.0
// AtomicFile (model/atomic_file.h): the one way the library replaces a file.
#include <gtest/gtest.h>
#include <dirent.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "vitrail/model/atomic_file.h"
#include "vitrail/model/checksum.h"
#include "vitrail/model/error.h"

namespace {

std::string makeDir() {
  char tmpl[] = "/tmp/vitrail-atomic-XXXXXX";
  return ::mkdtemp(tmpl);
}

std::vector<std::string> names(const std::string& dir) {
  std::vector<std::string> out;
  if (DIR* d = ::opendir(dir.c_str())) {
    while (const dirent* e = ::readdir(d))
      if (std::string(e->d_name) != "." && std::string(e->d_name) != "..") out.push_back(e->d_name);
    ::closedir(d);
  }
  return out;
}

std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

}  // namespace

TEST(AtomicFile, ReplacesTheFileOnlyOnCommitAndLeavesNoTemporary) {
  const std::string dir = makeDir(), path = dir + "/a.bin";
  vitrail::writeFileAtomically(path, "old", "test");
  {
    vitrail::AtomicFile f(path, "test");
    f.append("ne", 2);
    f.append("w!", 2);
    f.writeAt(3, "?", 1);
    EXPECT_EQ(slurp(path), "old");  // readers still see the old file
    EXPECT_EQ(names(dir).size(), 2u);
    EXPECT_NE(f.temporary().find("/.a.bin.tmp-"), std::string::npos);
    f.commit();
  }
  EXPECT_EQ(slurp(path), "new?");
  EXPECT_EQ(names(dir), std::vector<std::string>{"a.bin"});
}

TEST(AtomicFile, AnAbandonedFileLeavesTheOldOneAndNoTemporary) {
  const std::string dir = makeDir(), path = dir + "/b.bin";
  vitrail::writeFileAtomically(path, "keep", "test");
  {
    vitrail::AtomicFile f(path, "test", ".exr");
    EXPECT_EQ(f.temporary().substr(f.temporary().size() - 4), ".exr");
    f.append("lost", 4);
  }
  EXPECT_EQ(slurp(path), "keep");
  EXPECT_EQ(names(dir), std::vector<std::string>{"b.bin"});
}

TEST(AtomicFile, ConcurrentWritersNeverShareATemporary) {
  const std::string dir = makeDir(), path = dir + "/c.bin";
  vitrail::AtomicFile a(path, "test"), b(path, "test");
  EXPECT_NE(a.temporary(), b.temporary());
  a.append("a", 1);
  b.append("b", 1);
  b.commit();
  a.commit();
  EXPECT_EQ(slurp(path), "a");
  EXPECT_EQ(names(dir), std::vector<std::string>{"c.bin"});
}

TEST(AtomicFile, ErrorsNameTheFile) {
  try {
    vitrail::writeFileAtomically("/nonexistent-dir/x.bin", "x", "saveThing");
    FAIL() << "expected IoError";
  } catch (const vitrail::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("saveThing: cannot write '/nonexistent-dir/x.bin'"), std::string::npos)
        << e.what();
  }
  const std::string dir = makeDir();
  EXPECT_THROW(vitrail::AtomicFile(dir, "test"), vitrail::IoError);  // a directory, not a file
}

TEST(Checksum, IsFnv1a64) {
  // Published FNV-1a 64 test vectors: stored checksums depend on these constants.
  EXPECT_EQ(vitrail::fnv1a("", 0), 0xcbf29ce484222325ull);
  EXPECT_EQ(vitrail::fnv1a("a", 1), 0xaf63dc4c8601ec8cull);
  EXPECT_EQ(vitrail::fnv1a("foobar", 6), 0x85944171f73967e8ull);
  vitrail::Fnv1a h;
  h.add("foo", 3);
  h.add("bar", 3);
  EXPECT_EQ(h.value, vitrail::fnv1a("foobar", 6));
  EXPECT_EQ(vitrail::hex64(0xaf63dc4c8601ec8cull), "af63dc4c8601ec8c");
}

TEST(Checksum, FilesKeepTheBasisTheirFormatWasDefinedWith) {
  // LTM headers and dictionary files were checksummed from 1469598103934665603: changing it
  // would make every stored file fail its checksum.
  EXPECT_EQ(vitrail::kFileChecksumBasis, 1469598103934665603ull);
  EXPECT_EQ(vitrail::fnv1a("", 0, vitrail::kFileChecksumBasis), 1469598103934665603ull);
  EXPECT_NE(vitrail::fnv1a("a", 1, vitrail::kFileChecksumBasis), vitrail::fnv1a("a", 1));
}
