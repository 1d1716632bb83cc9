// SPDX-License-Identifier: Apache-2.0
#include "vitrail/recovery/tiled.h"

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <map>
#include <sstream>
#include <vector>

#include "vitrail/version.h"

namespace vitrail {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

std::string sysError(int err) { return std::strerror(err); }

// ----------------------------------------------------------------------------------------
// Hashing: 64-bit FNV-1a, enough to catch torn or flipped scratch data (not an adversary).

struct Fnv {
  std::uint64_t h = 0xcbf29ce484222325ull;
  void add(const void* data, std::size_t n) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (std::size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ull;
  }
};

std::uint64_t fnv(const void* data, std::size_t n) {
  Fnv f;
  f.add(data, n);
  return f.h;
}

std::string hex64(std::uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

// Exact text of a double (hexadecimal floating point), for the job descriptor.
std::string exact(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%a", v);
  return buf;
}

// ----------------------------------------------------------------------------------------
// Files: atomic writes, whole reads, the scratch directory.

void fsyncDirectory(const std::string& dir) {
  const int dfd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    (void)::fsync(dfd);
    ::close(dfd);
  }
}

/// Writes `bytes` to `dir/name` through a temporary in `dir`: write, fsync, rename, fsync dir.
void writeAtomically(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string path = dir + "/" + name;
  const std::string tmp = dir + "/.tmp-" + name + "-" + std::to_string(::getpid());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666);
  if (fd < 0) throw IoError(detail::concat("recover_tiled: cannot write '", tmp, "': ", sysError(errno)));
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t r = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (r < 0) {
      if (errno == EINTR) continue;
      const int err = errno;
      ::close(fd);
      ::unlink(tmp.c_str());
      throw IoError(detail::concat("recover_tiled: writing '", tmp, "' failed: ", sysError(err)));
    }
    done += std::size_t(r);
  }
  if (::fsync(fd) != 0 && errno != EINVAL && errno != ENOTSUP) {
    const int err = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    throw IoError(detail::concat("recover_tiled: fsync of '", tmp, "' failed: ", sysError(err)));
  }
  ::close(fd);
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    throw IoError(detail::concat("recover_tiled: cannot rename '", tmp, "' to '", path, "': ", sysError(err)));
  }
  fsyncDirectory(dir);
}

bool fileExists(const std::string& path) {
  struct stat st {};
  return ::stat(path.c_str(), &st) == 0;
}

/// Reads `length` bytes at `offset`; false if the file is missing or shorter.
bool readAt(int fd, std::uint64_t offset, std::size_t length, char* out) {
  std::size_t done = 0;
  while (done < length) {
    const ssize_t r = ::pread(fd, out + done, length - done, off_t(offset + done));
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return false;
    done += std::size_t(r);
  }
  return true;
}

bool readWhole(const std::string& path, std::string& out) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return false;
  struct stat st {};
  bool ok = ::fstat(fd, &st) == 0;
  if (ok) {
    out.resize(std::size_t(st.st_size));
    ok = readAt(fd, 0, out.size(), out.data());
  }
  ::close(fd);
  return ok;
}

/// Names this module writes in a scratch directory (never anything else is removed).
bool isScratchName(const std::string& n) {
  auto endsWith = [&](const char* suffix) {
    const std::size_t k = std::strlen(suffix);
    return n.size() >= k && n.compare(n.size() - k, k, suffix) == 0;
  };
  return n == "job.txt" || n == "lock" || endsWith(".vtile") || n.rfind(".tmp-", 0) == 0;
}

std::vector<std::string> listDirectory(const std::string& dir) {
  std::vector<std::string> names;
  if (DIR* d = ::opendir(dir.c_str())) {
    while (const dirent* e = ::readdir(d)) {
      const std::string n = e->d_name;
      if (n != "." && n != "..") names.push_back(n);
    }
    ::closedir(d);
  }
  return names;
}

/// Removes this module's files from `dir` (and `dir` if that empties it).
void removeScratch(const std::string& dir, bool keepLock) {
  for (const std::string& n : listDirectory(dir))
    if (isScratchName(n) && !(keepLock && n == "lock")) ::unlink((dir + "/" + n).c_str());
  if (!keepLock) ::rmdir(dir.c_str());
}

/// Holds `dir/lock` (flock): two recoveries never share a scratch directory. Released by the
/// kernel when the process dies, SIGKILL included.
class ScratchLock {
 public:
  explicit ScratchLock(const std::string& dir) : path_(dir + "/lock") {
    fd_ = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0666);
    if (fd_ < 0) throw IoError(detail::concat("recover_tiled: cannot create '", path_, "': ", sysError(errno)));
    if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
      ::close(fd_);
      fd_ = -1;
      throw IoError(detail::concat("recover_tiled: the scratch directory '", dir,
                                   "' is in use by another recovery (its lock is held)"));
    }
  }
  ~ScratchLock() {
    if (fd_ >= 0) ::close(fd_);
  }
  ScratchLock(const ScratchLock&) = delete;
  ScratchLock& operator=(const ScratchLock&) = delete;

 private:
  std::string path_;
  int fd_ = -1;
};

// ----------------------------------------------------------------------------------------
// Metadata as text (tile files carry their tile's solver outcomes for the final file).

std::string escape(const std::string& s) {
  std::string o;
  for (char ch : s) {
    if (ch == '\\') o += "\\\\";
    else if (ch == '\n') o += "\\n";
    else if (ch == '\t') o += "\\t";
    else o += ch;
  }
  return o;
}

std::string unescape(const std::string& s) {
  std::string o;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] == '\\' && i + 1 < s.size()) {
      const char n = s[++i];
      o += n == 'n' ? '\n' : n == 't' ? '\t' : n;
    } else {
      o += s[i];
    }
  }
  return o;
}

std::string metadataText(const Metadata& md) {
  std::string out;
  for (const auto& [k, v] : md) {
    out += escape(k);
    if (const auto* i = std::get_if<std::int64_t>(&v)) out += "\ti\t" + std::to_string(*i);
    else if (const auto* d = std::get_if<double>(&v)) out += "\td\t" + exact(*d);
    else out += "\ts\t" + escape(std::get<std::string>(v));
    out += "\n";
  }
  return out;
}

bool parseMetadata(const std::string& text, Metadata& md) {
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    const auto a = line.find('\t');
    if (a == std::string::npos || a + 2 >= line.size() || line[a + 2] != '\t') return false;
    const std::string key = unescape(line.substr(0, a)), value = line.substr(a + 3);
    const char type = line[a + 1];
    if (type == 'i') md[key] = std::int64_t(std::strtoll(value.c_str(), nullptr, 10));
    else if (type == 'd') md[key] = std::strtod(value.c_str(), nullptr);
    else if (type == 's') md[key] = unescape(value);
    else return false;
  }
  return true;
}

// ----------------------------------------------------------------------------------------
// Scratch tile files.
//
// Layout (native byte order: scratch never leaves the machine that wrote it):
//   "VTRTILE1", u32 kind, u32 reserved, i32 x, y, width, height, C, S, nu, u32 reserved,
//   u64 metadata length, metadata text, u64 row offsets[height + 1] (from the payload start),
//   u64 row checksums[height], u64 checksum of everything before it, then the payload.
// Row payload — banded: width·C·S·ν floats; coded: width·C·S u32 term counts then the row's
// CodeTerms; masses: width·C·S doubles.

enum class TileKind : std::uint32_t { Band = 1, Codes = 2, Masses = 3 };

struct TileData {
  TileKind kind = TileKind::Band;
  Region region;  ///< camera pixels (for partial reads: the rows read)
  int C = 0, S = 1, nu = 0;
  std::vector<float> band;               // Band: [rows][w][C][S][nu]
  std::vector<std::uint64_t> rowStart;   // Codes: [rows·w·C·S + 1]
  std::vector<CodeTerm> terms;           // Codes
  std::vector<double> mass;              // Masses: [rows·w·C·S]
  Metadata metadata;
};

static_assert(sizeof(CodeTerm) == 8, "scratch tiles store CodeTerm as 8 raw bytes");

constexpr char kTileMagic[8] = {'V', 'T', 'R', 'T', 'I', 'L', 'E', '1'};

template <class T>
void put(std::string& out, const T& v) {
  out.append(reinterpret_cast<const char*>(&v), sizeof(T));
}

std::string encodeTile(const TileData& t) {
  const int W = t.region.width, H = t.region.height, CS = t.C * t.S;
  std::vector<std::string> rows(static_cast<std::size_t>(H));
  for (int y = 0; y < H; ++y) {
    std::string& r = rows[std::size_t(y)];
    const std::size_t p0 = std::size_t(y) * W;
    if (t.kind == TileKind::Band) {
      const std::size_t n = std::size_t(W) * CS * t.nu;
      r.assign(reinterpret_cast<const char*>(t.band.data() + p0 * CS * t.nu), n * sizeof(float));
    } else if (t.kind == TileKind::Masses) {
      r.assign(reinterpret_cast<const char*>(t.mass.data() + p0 * CS), std::size_t(W) * CS * sizeof(double));
    } else {
      const std::size_t r0 = p0 * CS, r1 = (p0 + W) * CS;
      for (std::size_t k = r0; k < r1; ++k) put(r, std::uint32_t(t.rowStart[k + 1] - t.rowStart[k]));
      r.append(reinterpret_cast<const char*>(t.terms.data() + t.rowStart[r0]),
               std::size_t(t.rowStart[r1] - t.rowStart[r0]) * sizeof(CodeTerm));
    }
  }
  std::string out(kTileMagic, 8);
  put(out, std::uint32_t(t.kind));
  put(out, std::uint32_t(0));
  for (int v : {t.region.x, t.region.y, W, H, t.C, t.S, t.nu}) put(out, std::int32_t(v));
  put(out, std::uint32_t(0));
  const std::string meta = metadataText(t.metadata);
  put(out, std::uint64_t(meta.size()));
  out += meta;
  std::uint64_t offset = 0;
  put(out, offset);
  for (const std::string& r : rows) put(out, offset += r.size());
  for (const std::string& r : rows) put(out, fnv(r.data(), r.size()));
  put(out, fnv(out.data(), out.size()));
  for (const std::string& r : rows) out += r;
  return out;
}

/// What a tile file's header says; `ok` false if it is missing, torn or corrupt.
struct TileHeader {
  bool ok = false;
  std::string problem;
  TileKind kind = TileKind::Band;
  Region region;
  int C = 0, S = 0, nu = 0;
  Metadata metadata;
  std::vector<std::uint64_t> offsets, hashes;
  std::uint64_t payload = 0;  // file offset of the payload
};

template <class T>
bool take(const char*& p, const char* end, T& v) {
  if (std::size_t(end - p) < sizeof(T)) return false;
  std::memcpy(&v, p, sizeof(T));
  p += sizeof(T);
  return true;
}

TileHeader readTileHeader(int fd, std::uint64_t fileSize) {
  TileHeader h;
  constexpr std::size_t fixed = 8 + 4 + 4 + 7 * 4 + 4 + 8;
  std::string head(fixed, '\0');
  if (fileSize < fixed || !readAt(fd, 0, fixed, head.data())) return h.problem = "shorter than a header", h;
  if (std::memcmp(head.data(), kTileMagic, 8) != 0) return h.problem = "not a scratch tile", h;
  const char* p = head.data() + 8;
  const char* e = head.data() + head.size();
  std::uint32_t kind = 0, reserved = 0;
  std::int32_t v[7];
  std::uint64_t metaLen = 0;
  take(p, e, kind);
  take(p, e, reserved);
  for (auto& x : v) take(p, e, x);
  take(p, e, reserved);
  take(p, e, metaLen);
  if (kind < 1 || kind > 3 || v[2] < 1 || v[3] < 1 || v[3] > (1 << 20) || v[4] < 1 || v[5] < 1 || v[6] < 1)
    return h.problem = "implausible header", h;
  const std::uint64_t tableBytes = (2 * std::uint64_t(v[3]) + 2) * 8;
  if (metaLen > fileSize || fixed + metaLen + tableBytes > fileSize) return h.problem = "truncated header", h;
  std::string rest(std::size_t(metaLen + tableBytes), '\0');
  if (!readAt(fd, fixed, rest.size(), rest.data())) return h.problem = "truncated header", h;
  Fnv f;
  f.add(head.data(), head.size());
  f.add(rest.data(), rest.size() - 8);
  std::uint64_t stored = 0;
  std::memcpy(&stored, rest.data() + rest.size() - 8, 8);
  if (f.h != stored) return h.problem = "header checksum mismatch", h;
  h.kind = TileKind(kind);
  h.region = {v[0], v[1], v[2], v[3]};
  h.C = v[4], h.S = v[5], h.nu = v[6];
  if (!parseMetadata(rest.substr(0, std::size_t(metaLen)), h.metadata)) return h.problem = "bad metadata", h;
  const char* q = rest.data() + metaLen;
  h.offsets.resize(std::size_t(v[3]) + 1);
  h.hashes.resize(std::size_t(v[3]));
  for (auto& o : h.offsets) std::memcpy(&o, (q += 8) - 8, 8);
  for (auto& o : h.hashes) std::memcpy(&o, (q += 8) - 8, 8);
  h.payload = fixed + metaLen + tableBytes;
  for (std::size_t i = 0; i + 1 < h.offsets.size(); ++i)
    if (h.offsets[i + 1] < h.offsets[i]) return h.problem = "bad row table", h;
  if (h.offsets.front() != 0 || h.payload + h.offsets.back() != fileSize)
    return h.problem = "size does not match its row table", h;
  h.ok = true;
  return h;
}

/// Reads rows [a, b) of a tile file, verifying their checksums. Returns false (with `problem`)
/// if the file is missing, torn, corrupt or not what `expect` says.
bool readTileRows(const std::string& path, const TileHeader* expect, int a, int b, TileData& out, std::string& problem) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return problem = "missing", false;
  struct Closer {
    int fd;
    ~Closer() { ::close(fd); }
  } closer{fd};
  struct stat st {};
  if (::fstat(fd, &st) != 0) return problem = sysError(errno), false;
  const TileHeader h = readTileHeader(fd, std::uint64_t(st.st_size));
  if (!h.ok) return problem = h.problem, false;
  if (expect && (h.kind != expect->kind || !(h.region == expect->region) || h.C != expect->C || h.S != expect->S ||
                 h.nu != expect->nu))
    return problem = "written for another tile or layout", false;
  if (b < 0) b = h.region.height;
  const int W = h.region.width, CS = h.C * h.S;
  std::string bytes(std::size_t(h.offsets[b] - h.offsets[a]), '\0');
  if (!readAt(fd, h.payload + h.offsets[a], bytes.size(), bytes.data())) return problem = "truncated", false;
  out = TileData{};
  out.kind = h.kind;
  out.region = {h.region.x, h.region.y + a, W, b - a};
  out.C = h.C, out.S = h.S, out.nu = h.nu;
  out.metadata = h.metadata;
  if (h.kind == TileKind::Codes) out.rowStart.push_back(0);
  for (int y = a; y < b; ++y) {
    const char* r = bytes.data() + (h.offsets[y] - h.offsets[a]);
    const std::size_t n = std::size_t(h.offsets[y + 1] - h.offsets[y]);
    if (fnv(r, n) != h.hashes[y]) return problem = detail::concat("checksum mismatch in row ", y), false;
    if (h.kind == TileKind::Band) {
      if (n != std::size_t(W) * CS * h.nu * sizeof(float)) return problem = "bad row size", false;
      const std::size_t at = out.band.size();
      out.band.resize(at + n / sizeof(float));
      std::memcpy(out.band.data() + at, r, n);
    } else if (h.kind == TileKind::Masses) {
      if (n != std::size_t(W) * CS * sizeof(double)) return problem = "bad row size", false;
      const std::size_t at = out.mass.size();
      out.mass.resize(at + n / sizeof(double));
      std::memcpy(out.mass.data() + at, r, n);
    } else {
      const std::size_t head = std::size_t(W) * CS * 4;
      if (n < head) return problem = "bad row size", false;
      std::uint64_t total = 0;
      for (std::size_t k = 0; k < std::size_t(W) * CS; ++k) {
        std::uint32_t c = 0;
        std::memcpy(&c, r + 4 * k, 4);
        total += c;
        out.rowStart.push_back(out.rowStart.back() + c);
      }
      if (head + total * sizeof(CodeTerm) != n) return problem = "bad row size", false;
      const std::size_t at = out.terms.size();
      out.terms.resize(at + std::size_t(total));
      if (total) std::memcpy(static_cast<void*>(out.terms.data() + at), r + head, std::size_t(total) * sizeof(CodeTerm));
    }
  }
  return true;
}

// ----------------------------------------------------------------------------------------
// Metadata of the tiles, combined as a whole-image run reports it.

/// Integer metadata that every tile reports alike (sizes, options, flags); all other integers
/// are counts, summed over the tiles.
bool isSameForEveryTile(const std::string& k) {
  static const char* const keys[] = {"patterns", "window", "underdetermined", "distinct_frames", "light_planes",
                                     "shift", "support_cells", "atoms", "atom_window", "prune", "pruned_max_terms",
                                     "weight_bits", "tile_size", "tiles"};
  for (const char* key : keys)
    if (k == key) return true;
  return false;
}

/// Warnings are lines. Lines from several tiles that differ only in their numbers merge into
/// one: counts — a number opening the line or either side of " of " ("150 of 300 window(s)") —
/// are summed over the tiles, any other number takes its largest value ("largest 1e+30").
struct WarningSet {
  struct Line {
    std::vector<std::string> text;    // text between numbers (numbers + 1 pieces)
    std::vector<std::string> number;  // as written
    std::vector<char> summed;
    std::vector<double> value;
  };
  std::vector<Line> lines;
  static Line parse(const std::string& s) {
    Line l;
    std::string piece;
    std::size_t i = 0;
    while (i < s.size()) {
      const bool digitStart = std::isdigit(static_cast<unsigned char>(s[i])) &&
                              (i == 0 || !std::isalnum(static_cast<unsigned char>(s[i - 1])));
      if (!digitStart) {
        piece += s[i++];
        continue;
      }
      std::size_t j = i;
      while (j < s.size() && (std::isdigit(static_cast<unsigned char>(s[j])) || s[j] == '.' ||
                              ((s[j] == 'e' || s[j] == 'E') && j + 1 < s.size() &&
                               (std::isdigit(static_cast<unsigned char>(s[j + 1])) || s[j + 1] == '+' || s[j + 1] == '-')) ||
                              ((s[j] == '+' || s[j] == '-') && (s[j - 1] == 'e' || s[j - 1] == 'E'))))
        ++j;
      while (j > i && s[j - 1] == '.') --j;  // a sentence's full stop is not part of the number
      l.text.push_back(piece);
      piece.clear();
      l.number.push_back(s.substr(i, j - i));
      l.value.push_back(std::strtod(l.number.back().c_str(), nullptr));
      i = j;
    }
    l.text.push_back(piece);
    for (std::size_t k = 0; k < l.number.size(); ++k) {
      const bool integer = l.number[k].find_first_of(".eE") == std::string::npos;
      const std::string& before = l.text[k];
      const std::string& after = l.text[k + 1];
      const bool count = (k == 0 && before.empty()) ||
                         (before.size() >= 4 && before.compare(before.size() - 4, 4, " of ") == 0) ||
                         after.rfind(" of ", 0) == 0;
      l.summed.push_back(char(integer && count));
    }
    return l;
  }
  void add(const std::string& text) {
    std::istringstream in(text);
    std::string s;
    while (std::getline(in, s)) {
      Line l = parse(s);
      auto same = std::find_if(lines.begin(), lines.end(), [&](const Line& o) { return o.text == l.text; });
      if (same == lines.end()) {
        lines.push_back(std::move(l));
        continue;
      }
      for (std::size_t k = 0; k < l.number.size(); ++k) {
        if (same->summed[k]) {
          same->value[k] += l.value[k];
          same->number[k] = std::to_string(std::int64_t(same->value[k]));
        } else if (l.value[k] > same->value[k]) {
          same->value[k] = l.value[k];
          same->number[k] = l.number[k];
        }
      }
    }
  }
  std::string text() const {
    std::string out;
    for (const Line& l : lines) {
      if (!out.empty()) out += "\n";
      for (std::size_t k = 0; k < l.text.size(); ++k) {
        out += l.text[k];
        if (k < l.number.size()) out += l.number[k];
      }
    }
    return out;
  }
};

/// Tile metadata combined: integer counts summed, `max_*` maximised, means weighted by the tiles'
/// pixels, other values (method, options, sizes) as the tiles report them (the largest for
/// integers). Tiles whose light crop is dark in every frame are not solved (their rows are
/// zero, as a whole-image run finds) and add no counts.
struct MetadataMerger {
  Metadata md;
  WarningSet warnings;
  std::map<std::string, std::pair<double, double>> means;  // key → (weighted sum, weight)
  void add(const Metadata& tile, double weight = 1) {
    for (const auto& [k, v] : tile) {
      if (k == "warning") {
        if (const auto* s = std::get_if<std::string>(&v)) warnings.add(*s);
        continue;
      }
      if (const auto* d = std::get_if<double>(&v); d && k.find("mean") != std::string::npos) {
        auto& m = means[k];
        m.first += weight * *d;
        m.second += weight;
      }
      auto it = md.find(k);
      if (it == md.end()) {
        md[k] = v;
        continue;
      }
      if (const auto* i = std::get_if<std::int64_t>(&v)) {
        if (auto* o = std::get_if<std::int64_t>(&it->second)) *o = isSameForEveryTile(k) ? std::max(*o, *i) : *o + *i;
      } else if (const auto* d = std::get_if<double>(&v)) {
        if (auto* o = std::get_if<double>(&it->second))
          if (k.rfind("max_", 0) == 0) *o = std::max(*o, *d);
      }
    }
  }
  Metadata result() const {
    Metadata out = md;
    for (const auto& [k, m] : means)
      if (m.second > 0) out[k] = m.first / m.second;
    const std::string w = warnings.text();
    if (!w.empty()) out["warning"] = w;
    return out;
  }
};

// ----------------------------------------------------------------------------------------
// The job: what makes two runs the same recovery.

std::string geometryText(const BandGeometry& g) {
  std::string s = detail::concat("camera ", g.camera().width, "x", g.camera().height, " light ", g.light().width, "x",
                                 g.light().height, " window ", g.window(), " map ");
  if (!g.hasAffine()) return s + "default";
  for (double v : g.mapping().m) s += exact(v) + " ";
  return s;
}

/// Frame count, size, channels, each frame's description and a fingerprint of a small central
/// region of each (catches arrays replaced under the same description).
std::string sourceText(const char* name, const StackSource& src, int threads) {
  std::string s = detail::concat(name, " frames ", src.frames(), " size ", src.size().width, "x", src.size().height,
                                 " channels ", src.channels(), "\n");
  const Size2 sz = src.size();
  const Region probe{std::max(0, sz.width / 2 - 4), std::max(0, sz.height / 2 - 4), std::min(8, sz.width),
                     std::min(8, sz.height)};
  const ImageStack sample = readRegion(src, probe, threads);
  const std::size_t per = std::size_t(probe.area()) * src.channels();
  for (int p = 0; p < src.frames(); ++p)
    s += detail::concat(name, " ", p, " ", hex64(fnv(sample.data() + per * p, per * sizeof(float))), " ",
                        escape(src.describe(p)), "\n");
  return s;
}

std::string jobText(const StackSource& obs, const StackSource& light, const BandGeometry& g,
                    const TiledRecoveryOptions& o, int threads) {
  std::ostringstream s;
  s << "vitrail tiled recovery job, scratch format 1\n";
  s << "geometry " << geometryText(g) << "\n";
  s << "tile " << o.tile << "\n";
  if (o.method == TiledMethod::Banded) {
    s << "method banded tolerance " << exact(o.banded.tolerance) << " warm_start " << o.banded.warmStart << "\n";
  } else {
    const SparseRecoveryOptions& p = o.sparse;
    s << "method sparse mu_rule " << int(p.muRule) << " mu " << exact(p.mu) << " mu_scale " << exact(p.muScale)
      << " shift " << p.shift << " shift_mode " << int(p.shiftMode) << " coupled " << p.coupled << " tolerance "
      << exact(p.tolerance) << " drop_below " << exact(p.dropBelow) << " warm_start " << p.warmStart << "\n";
    s << "prune " << p.prune << " significance " << exact(p.pruning.significance) << " max_rss_increase "
      << exact(p.pruning.maxRssIncrease) << " max_terms " << p.pruning.maxTerms << " weight_bits "
      << p.pruning.weightBits << "\n";
    if (p.muRule == MuRule::PerPixel)
      s << "mu_map " << p.muMap.width() << "x" << p.muMap.height() << "x" << p.muMap.channels() << " "
        << hex64(fnv(p.muMap.pixels().data(), p.muMap.pixels().size() * sizeof(float))) << "\n";
    const Dictionary& d = *o.dictionary;
    s << "dictionary atoms " << d.size() << " window " << d.window() << " "
      << hex64(fnv(d.atoms().data(), d.atoms().size() * sizeof(float))) << " "
      << hex64(fnv(metadataText(d.metadata()).data(), metadataText(d.metadata()).size())) << "\n";
  }
  s << sourceText("observation", obs, threads) << sourceText("illumination", light, threads);
  return s.str();
}

/// The first line where two job descriptors differ, for the refusal message.
std::string firstDifference(const std::string& a, const std::string& b) {
  std::istringstream ia(a), ib(b);
  std::string la, lb;
  while (true) {
    const bool ga = bool(std::getline(ia, la)), gb = bool(std::getline(ib, lb));
    if (!ga && !gb) return "";
    if (!ga) la = "(nothing)";
    if (!gb) lb = "(nothing)";
    if (la != lb || !ga || !gb) return detail::concat("scratch has '", la, "', this run '", lb, "'");
  }
}

// ----------------------------------------------------------------------------------------
// Exact selection of the k-th smallest of many positive doubles that arrive in passes: a
// radix select on their bit patterns (monotone for non-negative doubles), 16 bits a pass, with
// one 65536-bin histogram per group — bounded memory however many values there are.

struct RadixSelect {
  int groups = 0;
  std::vector<std::uint64_t> prefix;   // per group: the bits fixed so far
  std::vector<std::uint64_t> k;        // per group: rank still sought within the prefix
  std::vector<std::uint64_t> counts;   // per group: positive values (first pass)
  std::vector<std::uint64_t> hist;     // groups × 65536
  int pass = 0;                        // 0: counting; 1..4: digit passes
  explicit RadixSelect(int g) : groups(g), prefix(g, 0), k(g, 0), counts(g, 0) {}
  static std::uint64_t bits(double v) {
    std::uint64_t b;
    std::memcpy(&b, &v, 8);
    return b;
  }
  void begin() {
    if (pass >= 1) hist.assign(std::size_t(groups) * 65536, 0);
  }
  void add(int g, double v) {
    if (!(v > 0)) return;  // the whole-image rule ranks positive masses only
    if (pass == 0) {
      ++counts[g];
      return;
    }
    const std::uint64_t b = bits(v);
    const int shift = 64 - 16 * pass;
    if (pass > 1 && (b >> (shift + 16)) != (prefix[g] >> (shift + 16))) return;
    ++hist[std::size_t(g) * 65536 + ((b >> shift) & 0xffff)];
  }
  void end() {
    if (pass == 0) {
      for (int g = 0; g < groups; ++g)
        k[g] = counts[g] ? std::uint64_t(0.99 * double(counts[g] - 1)) : 0;  // as recoverSparse ranks
    } else {
      const int shift = 64 - 16 * pass;
      for (int g = 0; g < groups; ++g) {
        if (!counts[g]) continue;
        std::uint64_t below = 0;
        for (std::uint64_t d = 0; d < 65536; ++d) {
          const std::uint64_t n = hist[std::size_t(g) * 65536 + d];
          if (below + n > k[g]) {
            prefix[g] |= d << shift;
            k[g] -= below;
            break;
          }
          below += n;
        }
      }
    }
    ++pass;
  }
  bool done() const { return pass == 5; }
  double value(int g) const {
    double v;
    std::memcpy(&v, &prefix[g], 8);
    return v;
  }
};

// ----------------------------------------------------------------------------------------
// The scheduler.

struct Grid {
  int tile = 0, cols = 0, rows = 0;
  Size2 camera;
  int count() const { return cols * rows; }
  Region region(int t) const {
    const int tx = t % cols, ty = t / cols;
    const int x0 = tx * tile, y0 = ty * tile;
    return {x0, y0, std::min(tile, camera.width - x0), std::min(tile, camera.height - y0)};
  }
};

std::string tileName(const char* stage, const Grid& grid, int t) {
  return detail::concat(stage, "-", t / grid.cols, "-", t % grid.cols, ".vtile");
}

/// Runs `body` with a progress callback covering [base, base + span) of the whole job.
struct JobProgress {
  const Progress& callback;
  double total = 1;
  Progress span(double base, double width) const {
    if (!callback) return Progress();
    return [this, base, width](double f) { return callback(std::min(1.0, (base + f * width) / total)); };
  }
  void at(double done, const char* who) const {
    if (callback && !callback(std::min(1.0, done / total)))
      throw Cancelled(detail::concat(who, ": cancelled (finished tiles are kept for a resume)"));
  }
};

}  // namespace

TileGeometry tileGeometry(const BandGeometry& g, const Region& t, int margin) {
  const Size2 cam = g.camera(), light = g.light();
  if (t.width < 1 || t.height < 1 || t.x < 0 || t.y < 0 || t.x > cam.width - t.width || t.y > cam.height - t.height)
    throw OutOfRange(detail::concat("tileGeometry: tile (x=", t.x, ", y=", t.y, ", width=", t.width, ", height=",
                                    t.height, ") is empty or leaves the ", cam.width, "x", cam.height, " camera"));
  require(margin >= 0, "tileGeometry: margin must be >= 0, got ", margin);
  std::vector<Anchor> anchors(std::size_t(t.area()));
  std::int64_t minX = std::numeric_limits<int>::max(), maxX = std::numeric_limits<int>::min();
  std::int64_t minY = minX, maxY = maxX;
  for (int y = 0; y < t.height; ++y)
    for (int x = 0; x < t.width; ++x) {
      const Anchor a = g.anchor(x + t.x, y + t.y);
      anchors[std::size_t(y) * t.width + x] = a;
      minX = std::min<std::int64_t>(minX, a.x), maxX = std::max<std::int64_t>(maxX, a.x);
      minY = std::min<std::int64_t>(minY, a.y), maxY = std::max<std::int64_t>(maxY, a.y);
    }
  // Every on-plane cell of every window (shifted by up to `margin`) lies in the crop, so a
  // cell is outside the crop exactly when it is outside the light plane.
  const std::int64_t h = g.halfWindow() + margin;
  const std::int64_t x0 = std::max<std::int64_t>(0, minX - h), x1 = std::min<std::int64_t>(light.width, maxX + h + 1);
  const std::int64_t y0 = std::max<std::int64_t>(0, minY - h), y1 = std::min<std::int64_t>(light.height, maxY + h + 1);
  TileGeometry out;
  out.camera = t;
  // No window reaches the plane: any one pixel serves (no window cell lands on it).
  out.light = x1 > x0 && y1 > y0 ? Region{int(x0), int(y0), int(x1 - x0), int(y1 - y0)} : Region{0, 0, 1, 1};

  // Per light axis, the offsets c for which floor(t(x, y) + c) is the wanted anchor at every
  // tile pixel form an interval [lo, hi); keep the translated offset when it is safely inside,
  // else move it the least amount inside (as cropGeometry does).
  const Affine2 m = g.mapping();
  Affine2 a = m;
  for (int axis = 0; axis < 2; ++axis) {
    const double ca = m.m[3 * axis], cb = m.m[3 * axis + 1];
    const double shiftBy = axis == 0 ? out.light.x : out.light.y;
    const double c0 = ca * t.x + cb * t.y + m.m[3 * axis + 2] - shiftBy;
    double lo = -kInf, hi = kInf;
    for (int y = 0; y < t.height; ++y)
      for (int x = 0; x < t.width; ++x) {
        const Anchor an = anchors[std::size_t(y) * t.width + x];
        const double tt = ca * (x + 0.5) + cb * (y + 0.5);
        const double A = (axis == 0 ? an.x : an.y) - shiftBy;
        lo = std::max(lo, A - tt);
        hi = std::min(hi, A + 1 - tt);
      }
    if (!(lo < hi))
      throw Error(detail::concat("tileGeometry: no affine map reproduces the anchors of ", g.describe(),
                                 " on the tile at (", t.x, ", ", t.y, ")"));
    const double slack = std::min((hi - lo) / 4, 1e-6);
    a.m[3 * axis + 2] = std::min(std::max(c0, lo + slack), hi - slack);
  }
  out.geometry = BandGeometry({t.width, t.height}, {out.light.width, out.light.height}, g.window(), a);
  for (int y = 0; y < t.height; ++y)
    for (int x = 0; x < t.width; ++x) {
      const Anchor want = anchors[std::size_t(y) * t.width + x];
      const Anchor got = out.geometry.anchor(x, y);
      if (got.x + out.light.x != want.x || got.y + out.light.y != want.y)
        throw Error(detail::concat("tileGeometry: the anchor of ", g.describe(), " at (", x + t.x, ", ", y + t.y,
                                   ") cannot be reproduced by an affine map in floating point"));
    }
  return out;
}

TiledRecoveryResult recoverTiled(const StackSource& obs, const StackSource& light, const BandGeometry& g,
                                 const TiledRecoveryOptions& o) {
  const char* who = "recover_tiled";
  // ---- Arguments, all refused before anything is written.
  require(!o.output.empty(), who, ": no output path");
  require(o.tile >= 1 && o.tile <= 65536, who, ": tile must be in [1, 65536] camera pixels, got ", o.tile);
  require(obs.frames() >= 1, who, ": no observations (P = 0)");
  require(obs.frames() == light.frames(), who, ": ", obs.frames(), " observation(s) but ", light.frames(),
          " illumination(s); each observation needs its illumination");
  require(obs.size() == g.camera(), who, ": observations are ", obs.size().width, "x", obs.size().height,
          " (W x H) but the geometry's camera is ", g.camera().width, "x", g.camera().height);
  require(light.size() == g.light(), who, ": illuminations are ", light.size().width, "x", light.size().height,
          " (W x H) but the geometry's light plane is ", g.light().width, "x", g.light().height);
  require(obs.channels() >= 1, who, ": observations have no channel");
  require(light.channels() == obs.channels() || light.channels() == 1, who, ": illuminations have ",
          light.channels(), " channel(s) and observations ", obs.channels(),
          "; they must match, or the light must have 1 (white)");
  const bool sparse = o.method == TiledMethod::Sparse;
  const int C = obs.channels();
  int S = 1, margin = 0;
  BandGeometry outGeometry = g;
  std::shared_ptr<const AtomSet> atoms;
  if (sparse) {
    require(o.dictionary && !o.dictionary->empty(), who, ": sparse recovery needs a dictionary");
    require(g.window() == o.dictionary->window(), who, ": the geometry's window is ", g.window(),
            " but the dictionary's atoms are ", o.dictionary->window(), "x", o.dictionary->window());
    require(o.sparse.shift >= 0 && o.sparse.shift <= 8, who, ": shift (delta) must be in [0, 8], got ", o.sparse.shift);
    require(!o.sparse.coupled || C == 3, who, ": coupled colour (eq. 12) needs 3 channels, got ", C);
    require(!(o.sparse.coupled && o.sparse.muRule == MuRule::Auto), who,
            ": coupled colour (eq. 12) with mu='auto' caps each light slot separately, which a tiled run cannot "
            "reproduce; give mu as a number, a per-pixel map or 'unbounded'");
    if (o.sparse.muRule == MuRule::PerPixel)
      require(o.sparse.muMap.width() == g.camera().width && o.sparse.muMap.height() == g.camera().height &&
                  o.sparse.muMap.channels() == C,
              who, ": the mu map is ", o.sparse.muMap.width(), "x", o.sparse.muMap.height(), "x",
              o.sparse.muMap.channels(), ", expected ", g.camera().width, "x", g.camera().height, "x", C);
    S = o.sparse.coupled ? C : 1;
    margin = o.sparse.shift;
    outGeometry = g.withWindow(g.window() + 2 * o.sparse.shift);
    atoms = atomSetOf(*o.dictionary);
  }
  const bool autoMu = sparse && o.sparse.muRule == MuRule::Auto;
  const int CS = C * S, nuOut = outGeometry.nu();
  const int threads = resolveThreads(o.threads);
  const std::string scratch = o.scratch.empty() ? o.output + ".partial" : o.scratch;
  {
    const auto slash = o.output.find_last_of('/');
    const std::string dir = slash == std::string::npos ? "." : slash == 0 ? "/" : o.output.substr(0, slash);
    struct stat st {};
    if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
      throw IoError(detail::concat(who, ": cannot write '", o.output, "': directory '", dir, "' does not exist"));
  }

  // A run killed while writing the file left its temporary (`.<name>.tmp-<pid>-…`, see
  // io/ltm_file.h) beside the output: remove those whose process is gone.
  {
    const auto slash = o.output.find_last_of('/');
    const std::string dir = slash == std::string::npos ? "." : slash == 0 ? "/" : o.output.substr(0, slash);
    const std::string prefix = "." + (slash == std::string::npos ? o.output : o.output.substr(slash + 1)) + ".tmp-";
    for (const std::string& n : listDirectory(dir)) {
      if (n.rfind(prefix, 0) != 0) continue;
      const long pid = std::strtol(n.c_str() + prefix.size(), nullptr, 10);
      if (pid > 0 && pid != long(::getpid()) && ::kill(pid_t(pid), 0) != 0 && errno == ESRCH)
        ::unlink((dir + "/" + n).c_str());
    }
  }

  // The job descriptor reads a little of every frame: a source that fails, fails before any
  // scratch exists.
  const std::string job = jobText(obs, light, g, o, threads);

  // ---- The scratch directory: lock, job descriptor, stale temporaries.
  if (::mkdir(scratch.c_str(), 0777) != 0 && errno != EEXIST)
    throw IoError(detail::concat(who, ": cannot create the scratch directory '", scratch, "': ", sysError(errno)));
  ScratchLock lock(scratch);
  {
    std::string previous;
    const bool had = readWhole(scratch + "/job.txt", previous);
    if (had && previous != job) {
      if (o.resume)
        throw InvalidArgument(detail::concat(
            who, ": the scratch directory '", scratch, "' holds tiles of another job (", firstDifference(previous, job),
            "); pass resume=false to discard them and start over, or give another scratch directory"));
      removeScratch(scratch, true);
    } else if (!had || !o.resume) {
      removeScratch(scratch, true);
    }
    for (const std::string& n : listDirectory(scratch))
      if (n.rfind(".tmp-", 0) == 0) ::unlink((scratch + "/" + n).c_str());
    if (!had || previous != job || !o.resume) writeAtomically(scratch, "job.txt", job);
  }

  Grid grid;
  grid.tile = o.tile;
  grid.camera = g.camera();
  grid.cols = (g.camera().width + o.tile - 1) / o.tile;
  grid.rows = (g.camera().height + o.tile - 1) / o.tile;
  const int T = grid.count();
  TiledRecoveryResult result;
  result.tiles = T;

  auto expectHeader = [&](TileKind kind, int t, int nu) {
    TileHeader h;
    h.kind = kind;
    h.region = grid.region(t);
    h.C = C;
    h.S = S;
    h.nu = nu;
    return h;
  };
  // A finished tile is one whose file verifies completely; a corrupt one is removed and redone.
  auto finished = [&](const char* stage, int t, TileKind kind, int nu) {
    const std::string path = scratch + "/" + tileName(stage, grid, t);
    if (!fileExists(path)) return false;
    TileData data;
    std::string problem;
    const TileHeader want = expectHeader(kind, t, nu);
    if (readTileRows(path, &want, 0, -1, data, problem)) return true;
    ::unlink(path.c_str());
    ++result.tilesCorrupt;
    return false;
  };
  auto loadTile = [&](const char* stage, int t, TileKind kind, int nu) {
    TileData data;
    std::string problem;
    const TileHeader want = expectHeader(kind, t, nu);
    const std::string path = scratch + "/" + tileName(stage, grid, t);
    if (!readTileRows(path, &want, 0, -1, data, problem))
      throw IoError(detail::concat(who, ": scratch tile '", path, "' became unreadable: ", problem));
    return data;
  };

  // Work units for progress: each tile of each pass, plus the file.
  const int passes = autoMu ? 2 : 1;
  JobProgress progress{o.progress, double(T) * passes + 1};
  double done = 0;

  // Reads a tile's stacks and solves it with the chosen method and `rule`.
  // Tiles whose light crop is dark in every frame: their windows see no light, which a
  // whole-image run solves as all-zero rows (the recoveries refuse an all-zero stack outright).
  std::int64_t darkTiles = 0;
  auto dark = [](const ImageStack& L) {
    const std::size_t n = std::size_t(L.count()) * L.height() * L.width() * L.channels();
    return std::all_of(L.data(), L.data() + n, [](float v) { return v == 0.f; });
  };
  auto solveTile = [&](const TileGeometry& tg, const ImageStack& Y, const ImageStack& L, MuRule rule,
                       const Image* muMap, double dropBelow, bool prune, const Progress& cb, int innerThreads) {
    if (dark(L)) {
      const BandGeometry tgo = tg.geometry.withWindow(outGeometry.window());
      const Coupling cp = S > 1 ? Coupling::Coupled : Coupling::PerChannel;
      return sparse ? Ltm::fromCodes(tgo, C, atoms, std::vector<std::uint64_t>(std::size_t(tgo.cameraPixels()) * CS + 1, 0),
                                     {}, cp)
                    : Ltm::zeros(tgo, C);
    }
    if (!sparse) {
      BandedRecoveryOptions bo = o.banded;
      bo.threads = innerThreads;
      bo.progress = cb;
      return recoverBanded(Y.view(), L.view(), tg.geometry, bo);
    }
    SparseRecoveryOptions so = o.sparse;
    so.threads = innerThreads;
    so.progress = cb;
    so.muRule = rule;
    so.dropBelow = dropBelow;
    so.prune = prune;
    if (rule == MuRule::PerPixel) so.muMap = *muMap;
    return recoverSparse(Y.view(), L.view(), tg.geometry, *o.dictionary, so);
  };
  auto cropMu = [&](const Region& r) {
    Image m(r.height, r.width, C);
    for (int y = 0; y < r.height; ++y)
      for (int x = 0; x < r.width; ++x)
        for (int c = 0; c < C; ++c)
          m.data()[(std::size_t(y) * r.width + x) * C + c] =
              o.sparse.muMap.data()[((std::size_t(y) + r.y) * g.camera().width + x + r.x) * C + c];
    return m;
  };
  auto toTileData = [&](const Ltm& ltm, const Region& r) {
    TileData d;
    d.region = r;
    d.C = C;
    d.S = S;
    d.metadata = ltm.metadata();
    if (ltm.kind() == LtmKind::Banded) {
      d.kind = TileKind::Band;
      d.nu = ltm.geometry().nu();
      d.band = ltm.band();
    } else {
      d.kind = TileKind::Codes;
      d.nu = nuOut;
      d.rowStart = ltm.rowStarts();
      d.terms = ltm.terms();
    }
    return d;
  };
  // Prunes negligible weights of each row exactly as recoverSparse does.
  auto prune = [&](TileData& d) {
    std::vector<std::uint64_t> rs{0};
    std::vector<CodeTerm> kept;
    for (std::size_t r = 0; r + 1 < d.rowStart.size(); ++r) {
      float top = 0;
      for (auto e = d.rowStart[r]; e < d.rowStart[r + 1]; ++e) top = std::max(top, d.terms[e].weight);
      const float cut = float(o.sparse.dropBelow) * top;
      for (auto e = d.rowStart[r]; e < d.rowStart[r + 1]; ++e)
        if (d.terms[e].weight > cut) kept.push_back(d.terms[e]);
      rs.push_back(kept.size());
    }
    d.rowStart = std::move(rs);
    d.terms = std::move(kept);
  };

  // ---- Pass 1 (the only pass unless mu is 'auto').
  const char* firstStage = autoMu ? "p1" : "tile";
  for (int t = 0; t < T; ++t) {
    progress.at(done, who);
    const TileKind kind = sparse ? TileKind::Codes : TileKind::Band;
    const bool have = autoMu ? finished("p1", t, kind, nuOut) && finished("mass", t, TileKind::Masses, 1)
                             : finished("tile", t, kind, nuOut);
    if (have) {
      (autoMu ? result.firstPassReused : result.tilesReused)++;
      done += 1;
      continue;
    }
    const Region r = grid.region(t);
    const TileGeometry tg = tileGeometry(g, r, margin);
    const ImageStack Y = readRegion(obs, r, threads);
    const ImageStack L = readRegion(light, tg.light, threads);
    Image mu;
    if (sparse && o.sparse.muRule == MuRule::PerPixel) mu = cropMu(r);
    // Auto's first pass keeps the raw solves: their masses are ranked, pruning comes last.
    darkTiles += dark(L);
    const Ltm ltm = solveTile(tg, Y, L, autoMu ? MuRule::Unbounded : o.sparse.muRule, &mu,
                              autoMu ? 0.0 : o.sparse.dropBelow, !autoMu && o.sparse.prune, progress.span(done, 1),
                              threads);
    TileData d = toTileData(ltm, r);
    if (autoMu) {
      // Row masses of the uncapped fit, before pruning: the transmittance estimates ranked below.
      TileData m;
      m.kind = TileKind::Masses;
      m.region = r;
      m.C = C;
      m.S = S;
      m.nu = 1;
      m.mass.resize(std::size_t(r.area()) * CS);
      for (std::size_t row = 0; row < m.mass.size(); ++row) {
        double sum = 0;
        for (auto e = d.rowStart[row]; e < d.rowStart[row + 1]; ++e) sum += d.terms[e].weight;
        m.mass[row] = sum;
      }
      writeAtomically(scratch, tileName("mass", grid, t), encodeTile(m));
    }
    writeAtomically(scratch, tileName(firstStage, grid, t), encodeTile(d));
    (autoMu ? result.firstPassComputed : result.tilesComputed)++;
    done += 1;
  }

  // ---- MuRule::Auto: the global percentile, then the outlier rows capped.
  if (autoMu) {
    RadixSelect select(CS);
    while (!select.done()) {
      select.begin();
      for (int t = 0; t < T; ++t) {
        const TileData m = loadTile("mass", t, TileKind::Masses, 1);
        for (std::size_t row = 0; row < m.mass.size(); ++row) select.add(int(row % CS), m.mass[row]);
      }
      select.end();
    }
    std::vector<double> bound(CS, kInf);
    for (int k = 0; k < CS; ++k)
      if (select.counts[k]) bound[k] = o.sparse.muScale * select.value(k);

    for (int t = 0; t < T; ++t) {
      progress.at(done, who);
      if (finished("tile", t, TileKind::Codes, nuOut)) {
        ++result.tilesReused;
        done += 1;
        continue;
      }
      const Region r = grid.region(t);
      TileData d = loadTile("p1", t, TileKind::Codes, nuOut);
      const TileData m = loadTile("mass", t, TileKind::Masses, 1);
      // Runs of consecutive outlier pixels along each tile row, solved again on their own.
      struct Run {
        int x, y, width;
      };
      std::vector<Run> runs;
      for (int y = 0; y < r.height; ++y)
        for (int x = 0; x < r.width; ++x) {
          bool outlier = false;
          for (int k = 0; k < CS; ++k) outlier |= m.mass[(std::size_t(y) * r.width + x) * CS + k] > bound[k];
          if (!outlier) continue;
          if (!runs.empty() && runs.back().y == y && runs.back().x + runs.back().width == x) ++runs.back().width;
          else runs.push_back({x, y, 1});
        }
      const bool needData = !runs.empty() || o.sparse.prune;
      const TileGeometry tg = tileGeometry(g, r, margin);
      const ImageStack Y = needData ? readRegion(obs, r, threads) : ImageStack();
      const ImageStack L = needData ? readRegion(light, tg.light, threads) : ImageStack();
      if (!runs.empty()) {
        const MemoryStackSource ys(Y.view()), ls(L.view());
        std::vector<Ltm> solved(runs.size());
        ProgressTracker tracker(std::int64_t(runs.size()), progress.span(done, 1));
        parallelFor(0, std::int64_t(runs.size()), threads, [&](std::int64_t i, int) {
          if (tracker.cancelled()) return;
          const Run& run = runs[std::size_t(i)];
          const Region local{run.x, run.y, run.width, 1};
          // Nested: the run's geometry inside the tile's crop keeps the full geometry's anchors.
          const TileGeometry rg = tileGeometry(tg.geometry, local, margin);
          const ImageStack ry = readRegion(ys, local, 1), rl = readRegion(ls, rg.light, 1);
          Image mu(1, run.width, C);
          for (int x = 0; x < run.width; ++x)
            for (int c = 0; c < C; ++c) {
              const double mass = m.mass[(std::size_t(run.y) * r.width + run.x + x) * CS + c];
              mu.data()[std::size_t(x) * C + c] = float(mass > bound[c] ? bound[c] : kInf);
            }
          solved[std::size_t(i)] =
              solveTile(rg, ry, rl, MuRule::PerPixel, &mu, o.sparse.dropBelow, false, Progress(), 1);
          tracker.advance(1);
        });
        tracker.throwIfCancelled(who);
        // Rows that were outliers take the capped solve; every other row its pruned first fit.
        prune(d);
        std::vector<std::vector<CodeTerm>> replaced(std::size_t(r.area()) * CS);
        std::vector<char> isReplaced(replaced.size(), 0);
        MetadataMerger merged;
        merged.add(d.metadata);
        for (std::size_t i = 0; i < runs.size(); ++i) {
          const Run& run = runs[i];
          const Ltm& s = solved[i];
          Metadata sm = s.metadata();
          // The runs' failed solves join the tile's count; their other lines (missing frames)
          // were counted by the first pass already, as a whole-image run counts them once.
          if (auto it = sm.find("warning"); it != sm.end())
            if (const auto* text = std::get_if<std::string>(&it->second)) {
              std::istringstream lines(*text);
              for (std::string line; std::getline(lines, line);)
                if (line.find("solve(s)") != std::string::npos) merged.warnings.add(line);
            }
          for (auto key : {"solves", "solver_failures", "fallbacks"}) {
            auto it = sm.find(key);
            if (it != sm.end()) {
              auto jt = merged.md.find(key);
              if (jt != merged.md.end())
                std::get<std::int64_t>(jt->second) += std::get<std::int64_t>(it->second);
            }
          }
          if (auto it = sm.find("max_kkt_violation"); it != sm.end())
            if (auto jt = merged.md.find("max_kkt_violation"); jt != merged.md.end())
              std::get<double>(jt->second) = std::max(std::get<double>(jt->second), std::get<double>(it->second));
          for (int x = 0; x < run.width; ++x)
            for (int c = 0; c < C; ++c) {
              const std::size_t row = (std::size_t(run.y) * r.width + run.x + x) * CS + c;
              if (!(m.mass[row] > bound[c])) continue;
              const std::size_t srow = s.rowIndex(x, 0, c);
              replaced[row].assign(s.termsBegin(srow), s.termsEnd(srow));
              isReplaced[row] = 1;
              ++result.rowsCapped;
            }
        }
        std::vector<std::uint64_t> rs{0};
        std::vector<CodeTerm> terms;
        for (std::size_t row = 0; row < replaced.size(); ++row) {
          if (isReplaced[row]) terms.insert(terms.end(), replaced[row].begin(), replaced[row].end());
          else terms.insert(terms.end(), d.terms.begin() + std::ptrdiff_t(d.rowStart[row]),
                            d.terms.begin() + std::ptrdiff_t(d.rowStart[row + 1]));
          rs.push_back(terms.size());
        }
        d.rowStart = std::move(rs);
        d.terms = std::move(terms);
        d.metadata = merged.result();
      } else {
        prune(d);
      }
      std::int64_t capped = 0;
      for (std::size_t row = 0; row < m.mass.size(); ++row) capped += m.mass[row] > bound[row % CS];
      d.metadata["rows_capped"] = capped;
      if (o.sparse.prune && !dark(L)) {
        // Compact codes as recoverSparse makes them: per row, on the row's own data, within the
        // caps the solves honoured (only the outlier rows were capped).
        Ltm tl = Ltm::fromCodes(tg.geometry.withWindow(outGeometry.window()), C, atoms, d.rowStart, d.terms,
                                S > 1 ? Coupling::Coupled : Coupling::PerChannel);
        tl.metadata() = d.metadata;
        CodePruningOptions po = o.sparse.pruning;
        po.threads = threads;
        po.progress = Progress();
        po.rowCaps.assign(m.mass.size(), kInf);
        for (std::size_t row = 0; row < m.mass.size(); ++row)
          if (m.mass[row] > bound[row % CS]) po.rowCaps[row] = bound[row % CS];
        pruneCodes(tl, Y.view(), L.view(), po);
        tl.metadata()["prune"] = std::int64_t(1);
        d.rowStart = tl.rowStarts();
        d.terms = tl.terms();
        d.metadata = tl.metadata();
      }
      writeAtomically(scratch, tileName("tile", grid, t), encodeTile(d));
      ++result.tilesComputed;
      done += 1;
    }
  }

  // A whole-image run refuses a light that is zero everywhere; so does this one (when it saw it).
  require(darkTiles == 0 || darkTiles < T || result.tilesReused + result.firstPassReused > 0, who,
          ": every illumination is zero where the windows look (", obs.frames(),
          " frame(s)): no light reached the glass, so nothing can be recovered");

  // ---- The file: metadata of every tile combined, then the rows streamed strip by strip.
  MetadataMerger merger;
  std::uint64_t totalTerms = 0;
  for (int t = 0; t < T; ++t) {
    const std::string path = scratch + "/" + tileName("tile", grid, t);
    const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) throw IoError(detail::concat(who, ": scratch tile '", path, "' vanished: ", sysError(errno)));
    struct stat st {};
    (void)::fstat(fd, &st);
    const TileHeader h = readTileHeader(fd, std::uint64_t(st.st_size));
    ::close(fd);
    if (!h.ok) throw IoError(detail::concat(who, ": scratch tile '", path, "' became unreadable: ", h.problem));
    merger.add(h.metadata, double(h.region.area()));
  }
  bool halfWeights = sparse;
  if (sparse) {
    // Term counts (and whether the weights fit HALF) need the rows; one streaming pass over the
    // tiles (verified as they are read).
    for (int t = 0; t < T; ++t) {
      const TileData tile = loadTile("tile", t, TileKind::Codes, nuOut);
      totalTerms += tile.terms.size();
      halfWeights = halfWeights && weightsFitHalf(tile.terms);
    }
  }
  Metadata md = merger.result();
  md.erase("rows_capped");
  if (autoMu) {
    md["mu_rule"] = std::string("auto-first-fit-mass-capped-at-p99");
    md["rows_capped"] = result.rowsCapped;
  }
  if (sparse) {
    const double rows = double(std::max<std::int64_t>(1, g.cameraPixels() * CS));
    md["mean_terms"] = double(totalTerms) / rows;
    if (auto it = md.find("pruned_terms_before"); it != md.end())
      if (const auto* n = std::get_if<std::int64_t>(&it->second)) md["pruned_mean_terms_before"] = double(*n) / rows;
  }
  md["tile_size"] = std::int64_t(o.tile);
  md["tiles"] = std::int64_t(T);
  md["recovery"] = std::string("tiled");

  LtmStreamHeader header;
  header.kind = sparse ? LtmKind::Coded : LtmKind::Banded;
  header.geometry = outGeometry;
  header.channels = C;
  header.coupling = S > 1 ? Coupling::Coupled : Coupling::PerChannel;
  header.atoms = atoms;
  header.terms = totalTerms;
  header.halfWeights = halfWeights;
  header.metadata = md;

  const int W = g.camera().width, Hc = g.camera().height;
  const LtmStripSource strips = [&](int y0, int y1) {
    progress.at(done + double(y0) / Hc, who);
    const int rows = y1 - y0;
    std::vector<float> band;
    std::vector<std::uint64_t> rs{0};
    std::vector<CodeTerm> terms;
    if (!sparse) band.resize(std::size_t(rows) * W * CS * nuOut);
    for (int ty = y0 / grid.tile; ty * grid.tile < y1; ++ty) {
      const int a = std::max(y0, ty * grid.tile), b = std::min(y1, (ty + 1) * grid.tile);
      std::vector<TileData> parts(std::size_t(grid.cols));
      for (int tx = 0; tx < grid.cols; ++tx) {
        const int t = ty * grid.cols + tx;
        const std::string path = scratch + "/" + tileName("tile", grid, t);
        std::string problem;
        const TileHeader want = expectHeader(sparse ? TileKind::Codes : TileKind::Band, t, nuOut);
        if (!readTileRows(path, &want, a - ty * grid.tile, b - ty * grid.tile, parts[std::size_t(tx)], problem))
          throw IoError(detail::concat(who, ": scratch tile '", path, "' became unreadable: ", problem));
      }
      for (int y = a; y < b; ++y)
        for (int tx = 0; tx < grid.cols; ++tx) {
          const TileData& p = parts[std::size_t(tx)];
          const int pw = p.region.width, py = y - a;
          if (!sparse) {
            const std::size_t n = std::size_t(pw) * CS * nuOut;
            std::memcpy(band.data() + ((std::size_t(y - y0) * W) + tx * grid.tile) * CS * nuOut,
                        p.band.data() + std::size_t(py) * n, n * sizeof(float));
          } else {
            const std::size_t r0 = std::size_t(py) * pw * CS, r1 = r0 + std::size_t(pw) * CS;
            for (std::size_t k = r0; k < r1; ++k) {
              terms.insert(terms.end(), p.terms.begin() + std::ptrdiff_t(p.rowStart[k]),
                           p.terms.begin() + std::ptrdiff_t(p.rowStart[k + 1]));
              rs.push_back(terms.size());
            }
          }
        }
    }
    const BandGeometry sg = cropGeometry(outGeometry, 0, y0, W, rows);
    return sparse ? Ltm::fromCodes(sg, C, atoms, std::move(rs), std::move(terms), header.coupling)
                  : Ltm::fromBand(sg, C, std::move(band), header.coupling);
  };
  saveLtmStreamed(header, strips, o.output, o.file);
  // The file is in place under its name: only now may the tiles go.
  removeScratch(scratch, false);
  progress.at(done + 1, who);

  result.path = o.output;
  result.metadata = md;
  result.metadata["tiles_computed"] = std::int64_t(result.tilesComputed);
  result.metadata["tiles_reused"] = std::int64_t(result.tilesReused);
  result.metadata["tiles_corrupt"] = std::int64_t(result.tilesCorrupt);
  if (autoMu) {
    result.metadata["first_pass_tiles_computed"] = std::int64_t(result.firstPassComputed);
    result.metadata["first_pass_tiles_reused"] = std::int64_t(result.firstPassReused);
  }
  return result;
}

}  // namespace vitrail
