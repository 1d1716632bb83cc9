// SPDX-License-Identifier: Apache-2.0
#include "vitrail/learning/dictionary.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <type_traits>

#include "vitrail/model/atomic_file.h"
#include "vitrail/model/checksum.h"

namespace vitrail {

namespace {

constexpr char kMagic[8] = {'V', 'T', 'R', 'L', 'D', 'I', 'C', 'T'};
constexpr std::uint32_t kVersion = 1;
constexpr std::uint32_t kHistoryFields = 10;  // LearningRecord's fields, in declaration order
constexpr int kMaxWindow = 255;
constexpr std::uint32_t kMaxAtoms = 1u << 24;

// Explicit little-endian encoding, so that files are the same on every host.
class Writer {
 public:
  void bytes(const void* p, std::size_t n) { out_.append(static_cast<const char*>(p), n); }
  void u8(std::uint8_t v) { out_.push_back(char(v)); }
  void u32(std::uint32_t v) {
    for (int i = 0; i < 4; ++i) out_.push_back(char((v >> (8 * i)) & 0xff));
  }
  void u64(std::uint64_t v) {
    for (int i = 0; i < 8; ++i) out_.push_back(char((v >> (8 * i)) & 0xff));
  }
  void i64(std::int64_t v) { u64(std::uint64_t(v)); }
  void f64(double v) {
    std::uint64_t u;
    std::memcpy(&u, &v, 8);
    u64(u);
  }
  void f32(float v) {
    std::uint32_t u;
    std::memcpy(&u, &v, 4);
    u32(u);
  }
  void str(const std::string& s) {
    u32(std::uint32_t(s.size()));
    bytes(s.data(), s.size());
  }
  std::string& buffer() { return out_; }

 private:
  std::string out_;
};

class Reader {
 public:
  Reader(const std::string& data, std::size_t end, const std::string& path) : d_(data), end_(end), path_(path) {}
  [[noreturn]] void fail(const std::string& what) const {
    throw FormatError(detail::concat("loadDictionary: '", path_, "': ", what));
  }
  void need(std::size_t n, const char* what) const {
    if (end_ - pos_ < n)
      fail(detail::concat("truncated or corrupt: ", what, " needs ", n, " bytes at offset ", pos_, " but only ",
                          end_ - pos_, " remain"));
  }
  std::uint8_t u8(const char* what) {
    need(1, what);
    return std::uint8_t(d_[pos_++]);
  }
  std::uint32_t u32(const char* what) {
    need(4, what);
    std::uint32_t v = 0;
    for (int i = 0; i < 4; ++i) v |= std::uint32_t(std::uint8_t(d_[pos_ + i])) << (8 * i);
    pos_ += 4;
    return v;
  }
  std::uint64_t u64(const char* what) {
    need(8, what);
    std::uint64_t v = 0;
    for (int i = 0; i < 8; ++i) v |= std::uint64_t(std::uint8_t(d_[pos_ + i])) << (8 * i);
    pos_ += 8;
    return v;
  }
  std::int64_t i64(const char* what) { return std::int64_t(u64(what)); }
  double f64(const char* what) {
    const std::uint64_t u = u64(what);
    double v;
    std::memcpy(&v, &u, 8);
    return v;
  }
  float f32(const char* what) {
    const std::uint32_t u = u32(what);
    float v;
    std::memcpy(&v, &u, 4);
    return v;
  }
  std::string str(const char* what) {
    const std::uint32_t n = u32(what);
    need(n, what);
    std::string s = d_.substr(pos_, n);
    pos_ += n;
    return s;
  }
  std::size_t pos() const { return pos_; }

 private:
  const std::string& d_;
  std::size_t end_;
  std::size_t pos_ = 0;
  const std::string& path_;
};

bool sameBits(double a, double b) { return std::memcmp(&a, &b, sizeof(double)) == 0; }

}  // namespace

Dictionary Dictionary::fromAtoms(int window, std::vector<float> atoms, Metadata metadata) {
  require(window > 0 && window % 2 == 1, "Dictionary: window must be a positive odd number, got ", window);
  const std::size_t nu = std::size_t(window) * window;
  require(!atoms.empty() && atoms.size() % nu == 0, "Dictionary: expected K x ", nu, " atom weights (window ",
          window, "), got ", atoms.size());
  const std::size_t K = atoms.size() / nu;
  require(K <= kMaxAtoms, "Dictionary: at most ", kMaxAtoms, " atoms, got ", K);
  for (std::size_t k = 0; k < K; ++k) {
    float* a = atoms.data() + k * nu;
    double mass = 0;
    for (std::size_t m = 0; m < nu; ++m) {
      require(std::isfinite(a[m]), "Dictionary: atom ", k, " has a non-finite weight at cell ", m, " (", a[m], ")");
      require(a[m] >= 0.f, "Dictionary: atom ", k, " has a negative weight at cell ", m, " (", a[m],
              "); atoms must be non-negative");
      mass += a[m];
    }
    require(mass > 0 && std::isfinite(mass), "Dictionary: atom ", k, " is all zero (or its mass overflows)");
    // Atoms already of unit mass to float precision are kept bit for bit, so that reading back a
    // saved dictionary through fromAtoms is lossless.
    if (std::abs(mass - 1.0) <= 4e-7 * std::sqrt(double(nu))) continue;
    for (std::size_t m = 0; m < nu; ++m) a[m] = float(a[m] / mass);
  }
  Dictionary d;
  d.window_ = window;
  d.atoms_ = std::move(atoms);
  d.metadata_ = std::move(metadata);
  d.metadata_["atoms"] = std::int64_t(K);
  d.metadata_["window"] = std::int64_t(window);
  d.metadata_["normalisation"] = std::string("unit-mass");
  return d;
}

Eigen::MatrixXd Dictionary::unitL2Atoms(Eigen::VectorXd* l2Norms) const {
  const int K = size(), n = nu();
  Eigen::MatrixXd Dt(n, K);
  if (l2Norms) l2Norms->resize(K);
  for (int k = 0; k < K; ++k) {
    const float* a = atom(k);
    double s = 0;
    for (int m = 0; m < n; ++m) s += double(a[m]) * a[m];
    s = std::sqrt(s);
    const double inv = s > 0 ? 1.0 / s : 0.0;
    for (int m = 0; m < n; ++m) Dt(m, k) = a[m] * inv;
    if (l2Norms) (*l2Norms)[k] = s;
  }
  return Dt;
}

std::vector<float> Dictionary::decode(const float* codes, std::int64_t n) const {
  const int K = size(), v = nu();
  std::vector<float> out(std::size_t(n) * v, 0.f);
  for (std::int64_t i = 0; i < n; ++i) {
    float* o = out.data() + std::size_t(i) * v;
    for (int k = 0; k < K; ++k) {
      const float a = codes[i * K + k];
      if (a == 0.f) continue;  // codes are sparse
      const float* d = atom(k);
      for (int j = 0; j < v; ++j) o[j] += a * d[j];
    }
  }
  return out;
}

bool operator==(const Dictionary& a, const Dictionary& b) {
  if (a.window_ != b.window_ || a.atoms_.size() != b.atoms_.size() || a.metadata_ != b.metadata_ ||
      a.history_.size() != b.history_.size())
    return false;
  if (!a.atoms_.empty() && std::memcmp(a.atoms_.data(), b.atoms_.data(), a.atoms_.size() * sizeof(float)) != 0)
    return false;
  for (std::size_t i = 0; i < a.history_.size(); ++i) {
    const LearningRecord &x = a.history_[i], &y = b.history_[i];
    if (x.epoch != y.epoch || x.samples != y.samples || x.reseeded != y.reseeded ||
        !sameBits(x.objective, y.objective) || !sameBits(x.updated, y.updated) ||
        !sameBits(x.l1, y.l1) || !sameBits(x.nonZeros, y.nonZeros) ||
        !sameBits(x.snrDb, y.snrDb) || !sameBits(x.lambda, y.lambda) || !sameBits(x.seconds, y.seconds))
      return false;
  }
  return true;
}

void saveDictionary(const Dictionary& dict, const std::string& path) {
  require(!dict.empty(), "saveDictionary: the dictionary is empty");
  Writer w;
  w.bytes(kMagic, sizeof kMagic);
  w.u32(kVersion);
  w.u32(std::uint32_t(dict.size()));
  w.u32(std::uint32_t(dict.window()));
  w.u32(std::uint32_t(dict.metadata().size()));
  for (const auto& [key, value] : dict.metadata()) {
    w.str(key);
    w.u8(std::uint8_t(value.index()));
    std::visit(
        [&](const auto& v) {
          using T = std::decay_t<decltype(v)>;
          if constexpr (std::is_same_v<T, std::int64_t>) w.i64(v);
          else if constexpr (std::is_same_v<T, double>) w.f64(v);
          else w.str(v);
        },
        value);
  }
  w.u32(std::uint32_t(dict.history().size()));
  w.u32(kHistoryFields);
  for (const LearningRecord& r : dict.history()) {
    w.i64(r.epoch);
    w.i64(r.samples);
    w.f64(r.objective);
    w.f64(r.updated);
    w.f64(r.l1);
    w.f64(r.nonZeros);
    w.f64(r.snrDb);
    w.f64(r.lambda);
    w.i64(r.reseeded);
    w.f64(r.seconds);
  }
  for (float v : dict.atoms()) w.f32(v);
  std::string& buf = w.buffer();
  w.u64(fnv1a(buf.data(), buf.size(), kFileChecksumBasis));

  writeFileAtomically(path, buf, "saveDictionary");
}

Dictionary loadDictionary(const std::string& path) {
  std::string data;
  {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw IoError(detail::concat("loadDictionary: cannot open '", path, "' for reading"));
    data.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
    if (in.bad()) throw IoError(detail::concat("loadDictionary: reading '", path, "' failed"));
  }
  auto fail = [&](const std::string& what) -> void {
    throw FormatError(detail::concat("loadDictionary: '", path, "': ", what));
  };
  if (data.size() < sizeof kMagic || std::memcmp(data.data(), kMagic, sizeof kMagic) != 0)
    fail("not a VITRAIL dictionary file (wrong magic; expected \"VTRLDICT\")");
  if (data.size() < sizeof kMagic + 8) fail("truncated: the file ends inside its header");
  // The body ends where the 8-byte checksum starts; parse it first so truncation is reported as such.
  Reader r(data, data.size() - 8, path);
  r.need(sizeof kMagic, "magic");
  for (std::size_t i = 0; i < sizeof kMagic; ++i) r.u8("magic");
  const std::uint32_t version = r.u32("version");
  if (version != kVersion)
    fail(detail::concat("unsupported format version ", version, " (this library reads version ", kVersion, ")"));
  const std::uint32_t K = r.u32("atom count");
  const std::uint32_t w = r.u32("window");
  if (K == 0 || K > kMaxAtoms) fail(detail::concat("invalid atom count ", K));
  if (w == 0 || w % 2 == 0 || w > std::uint32_t(kMaxWindow)) fail(detail::concat("invalid window ", w));
  Metadata md;
  const std::uint32_t nMeta = r.u32("metadata count");
  for (std::uint32_t i = 0; i < nMeta; ++i) {
    std::string key = r.str("metadata key");
    const std::uint8_t type = r.u8("metadata type");
    switch (type) {
      case 0: md[key] = r.i64("metadata integer"); break;
      case 1: md[key] = r.f64("metadata real"); break;
      case 2: md[key] = r.str("metadata text"); break;
      default: fail(detail::concat("metadata entry '", key, "' has unknown type ", int(type)));
    }
  }
  std::vector<LearningRecord> history(r.u32("history count"));
  const std::uint32_t fields = r.u32("history field count");
  if (fields < kHistoryFields)
    fail(detail::concat("history records have ", fields, " fields, expected at least ", kHistoryFields));
  r.need(std::size_t(history.size()) * fields * 8, "history");
  for (LearningRecord& h : history) {
    h.epoch = int(r.i64("history"));
    h.samples = r.i64("history");
    h.objective = r.f64("history");
    h.updated = r.f64("history");
    h.l1 = r.f64("history");
    h.nonZeros = r.f64("history");
    h.snrDb = r.f64("history");
    h.lambda = r.f64("history");
    h.reseeded = int(r.i64("history"));
    h.seconds = r.f64("history");
    for (std::uint32_t f = kHistoryFields; f < fields; ++f) r.u64("history");  // fields of later versions
  }
  const std::size_t count = std::size_t(K) * w * w;
  r.need(count * 4, "atoms");
  std::vector<float> atoms(count);
  for (float& v : atoms) v = r.f32("atoms");
  if (r.pos() != data.size() - 8)
    fail(detail::concat("corrupt: ", data.size() - 8 - r.pos(), " unexpected bytes before the checksum"));
  std::uint64_t stored = 0;
  for (int i = 0; i < 8; ++i) stored |= std::uint64_t(std::uint8_t(data[data.size() - 8 + i])) << (8 * i);
  if (stored != fnv1a(data.data(), data.size() - 8, kFileChecksumBasis)) fail("corrupt: checksum mismatch");
  for (std::size_t i = 0; i < count; ++i)
    if (!(atoms[i] >= 0.f) || !std::isfinite(atoms[i]))
      fail(detail::concat("atom ", i / (std::size_t(w) * w), " has an invalid weight ", atoms[i]));

  Dictionary d;
  d.window_ = int(w);
  d.atoms_ = std::move(atoms);
  d.metadata_ = std::move(md);
  d.history_ = std::move(history);
  return d;
}

}  // namespace vitrail
