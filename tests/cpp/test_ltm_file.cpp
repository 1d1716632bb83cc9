// LTM files (OpenEXR): bit-exact round trips, region reads, atomic saves, malformed input.
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <random>

#include "temp_dir.h"
#include "vitrail/io/dictionary_file.h"
#include "vitrail/io/ltm_file.h"
#include "vitrail/relight/relight.h"

using namespace vitrail;
namespace fs = std::filesystem;

namespace {

/// A fresh directory under the system temp dir, removed with everything in it.
// Scratch directories named after this file's tests.
struct TempDir : vitrail::testing::TempDir {
  TempDir() : vitrail::testing::TempDir("vitrail-ltmfile") {}
};

std::string readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void writeBytes(const std::string& path, const std::string& data) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(data.data(), std::streamsize(data.size()));
}

/// Random weights, with awkward values (denormals, -0, huge) mixed in; structural zeros kept.
Ltm randomBanded(const BandGeometry& g, int C, Coupling cp, std::mt19937& rng) {
  Ltm t = Ltm::zeros(g, C, cp);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  const int S = t.slots(), nu = g.nu();
  const float specials[] = {std::numeric_limits<float>::denorm_min(), -0.f, 3.0e38f, 1e-30f, -2.5f};
  std::size_t k = 0;
  for (int y = 0; y < g.camera().height; ++y)
    for (int x = 0; x < g.camera().width; ++x)
      for (int c = 0; c < C; ++c)
        for (int i = 0; i < S * nu; ++i, ++k) {
          const float r = u(rng);
          t.weights(x, y, c)[i] = r < 0.3f ? 0.f : (k % 97 == 0 ? specials[(k / 97) % 5] : u(rng));
        }
  clearStructuralZeros(t);
  return t;
}

std::shared_ptr<AtomSet> randomAtoms(int K, int wd, std::mt19937& rng) {
  auto a = std::make_shared<AtomSet>();
  a->count = K;
  a->window = wd;
  a->atoms.resize(std::size_t(K) * wd * wd);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (int k = 0; k < K; ++k) {
    float sum = 0;
    for (int i = 0; i < wd * wd; ++i) sum += a->atoms[std::size_t(k) * wd * wd + i] = u(rng) < 0.5f ? 0.f : u(rng);
    if (sum == 0) a->atoms[std::size_t(k) * wd * wd] = sum = 1;
    for (int i = 0; i < wd * wd; ++i) a->atoms[std::size_t(k) * wd * wd + i] /= sum;
  }
  a->metadata["material"] = std::string("test glass");
  a->metadata["atoms"] = std::int64_t(K);
  return a;
}

Ltm randomCoded(const BandGeometry& g, int C, Coupling cp, std::shared_ptr<AtomSet> atoms, int maxTerms,
                std::mt19937& rng, bool exactlyMax = false) {
  const int S = cp == Coupling::Coupled ? C : 1, o = (g.window() - atoms->window) / 2;
  const std::size_t rows = std::size_t(g.cameraPixels()) * C * S;
  std::vector<std::uint64_t> rs{0};
  std::vector<CodeTerm> terms;
  std::uniform_int_distribution<int> nterms(0, maxTerms), atom(0, atoms->count - 1), shift(-o, o);
  std::uniform_real_distribution<float> u(0.f, 2.f);
  for (std::size_t r = 0; r < rows; ++r) {
    const int n = exactlyMax ? maxTerms : nterms(rng);
    for (int e = 0; e < n; ++e)
      terms.push_back(CodeTerm{std::uint16_t(atom(rng)), std::int8_t(shift(rng)), std::int8_t(shift(rng)),
                               e == 3 ? 0.f : u(rng)});
    rs.push_back(terms.size());
  }
  return Ltm::fromCodes(g, C, std::move(atoms), std::move(rs), std::move(terms), cp);
}

bool sameBits(const std::vector<float>& a, const std::vector<float>& b) {
  return a.size() == b.size() && (a.empty() || std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0);
}

void expectSameCodes(const Ltm& a, const Ltm& b) {
  ASSERT_EQ(b.kind(), LtmKind::Coded);
  EXPECT_EQ(a.rowStarts(), b.rowStarts());
  ASSERT_EQ(a.terms().size(), b.terms().size());
  for (std::size_t e = 0; e < a.terms().size(); ++e) {
    const CodeTerm &x = a.terms()[e], &y = b.terms()[e];
    ASSERT_TRUE(x.atom == y.atom && x.dx == y.dx && x.dy == y.dy &&
                std::memcmp(&x.weight, &y.weight, sizeof(float)) == 0)
        << "term " << e;
  }
  EXPECT_EQ(a.atoms().count, b.atoms().count);
  EXPECT_EQ(a.atoms().window, b.atoms().window);
  EXPECT_TRUE(sameBits(a.atoms().atoms, b.atoms().atoms));
  EXPECT_EQ(a.atoms().metadata, b.atoms().metadata);
}

Image randomLight(const BandGeometry& g, int C, std::mt19937& rng) {
  Image l(g.light().height, g.light().width, C);
  std::uniform_real_distribution<float> u(0.f, 4.f);
  for (float& v : l.pixels()) v = u(rng);
  return l;
}

std::vector<BandGeometry> geometries() {
  return {BandGeometry({12, 8}, {6, 4}, 3),
          BandGeometry({7, 5}, {3, 11}, 3),
          BandGeometry({4, 3}, {10, 9}, 5),
          BandGeometry({9, 7}, {5, 4}, 1),
          BandGeometry({5, 4}, {3, 2}, 7),
          BandGeometry({8, 6}, {8, 6}, 3, Affine2{{1.0, 0.0, -2.5, 0.0, 1.0, 1.75}}),
          BandGeometry({10, 8}, {7, 6}, 5, Affine2{{0.5, 0.25, 0.125, -0.125, 0.75, 0.5}})};
}

/// The band of camera region (x0, y0, w, h) cut out of a whole LTM's band.
std::vector<float> cropBand(const Ltm& t, int x0, int y0, int w, int h) {
  std::vector<float> out;
  const int n = t.channels() * t.rowLength();
  for (int y = y0; y < y0 + h; ++y)
    for (int x = x0; x < x0 + w; ++x) out.insert(out.end(), t.weights(x, y, 0), t.weights(x, y, 0) + n);
  return out;
}

}  // namespace

TEST(LtmFile, BandedRoundTripIsBitExact) {
  TempDir dir;
  std::mt19937 rng(1);
  int n = 0;
  for (const BandGeometry& g : geometries())
    for (Coupling cp : {Coupling::PerChannel, Coupling::Coupled})
      for (int C : {1, 2, 3}) {
        const Ltm t = randomBanded(g, C, cp, rng);
        const std::string path = dir.file("band" + std::to_string(n++) + ".exr");
        LtmFileOptions o;
        o.compression = ExrCompression(n % 5);  // every lossless codec
        o.mosaicTile = 1 + n % 40;
        saveLtm(t, path, o);
        const Ltm r = loadLtm(path);
        ASSERT_EQ(r.kind(), LtmKind::Banded);
        EXPECT_EQ(r.geometry(), g);
        EXPECT_EQ(r.channels(), C);
        EXPECT_EQ(r.coupling(), cp);
        ASSERT_TRUE(sameBits(r.band(), t.band())) << g.describe() << " C=" << C;
      }
}

TEST(LtmFile, CodedRoundTripIsBitExactAndRelightsIdentically) {
  TempDir dir;
  std::mt19937 rng(2);
  int n = 0;
  for (const BandGeometry& g0 : geometries())
    for (Coupling cp : {Coupling::PerChannel, Coupling::Coupled})
      for (int C : {1, 3}) {
        const BandGeometry g = g0.withWindow(g0.window() + 4);  // room for shifts of up to 2 cells
        const Ltm t = randomCoded(g, C, cp, randomAtoms(37, g0.window(), rng), 8, rng);
        const std::string path = dir.file("codes" + std::to_string(n++) + ".exr");
        LtmFileOptions o;
        o.compression = ExrCompression(n % 5);
        o.codeTile = 1 + n % 7;
        saveLtm(t, path, o);
        const Ltm r = loadLtm(path);
        EXPECT_EQ(r.geometry(), g);
        EXPECT_EQ(r.channels(), C);
        EXPECT_EQ(r.coupling(), cp);
        expectSameCodes(t, r);
        const Image l = randomLight(g, C, rng);
        EXPECT_TRUE(sameBits(relight(t, l.view()).pixels(), relight(r, l.view()).pixels()));
      }
}

TEST(LtmFile, EmptyCodesRoundTrip) {
  TempDir dir;
  std::mt19937 rng(3);
  const BandGeometry g({5, 3}, {5, 3}, 3);
  const Ltm t = randomCoded(g, 3, Coupling::PerChannel, randomAtoms(1, 3, rng), 0, rng);
  saveLtm(t, dir.file("empty.exr"));
  const Ltm r = loadLtm(dir.file("empty.exr"));
  expectSameCodes(t, r);
  EXPECT_EQ(r.terms().size(), 0u);
}

TEST(LtmFile, MetadataRoundTripsWithTypes) {
  TempDir dir;
  std::mt19937 rng(4);
  Ltm t = randomBanded(BandGeometry({4, 4}, {4, 4}, 3), 1, Coupling::PerChannel, rng);
  Metadata& md = t.metadata();
  md["method"] = std::string("eq7");
  md["P"] = std::int64_t(100);
  md["neg"] = std::int64_t(-7);
  md["int32max"] = std::int64_t(std::numeric_limits<std::int32_t>::max());
  md["int32min"] = std::int64_t(std::numeric_limits<std::int32_t>::min());
  md["big"] = std::int64_t(1) << 40;
  md["int64max"] = std::numeric_limits<std::int64_t>::max();
  md["int64min"] = std::numeric_limits<std::int64_t>::min();
  md["pi"] = 3.141592653589793;
  md["tiny"] = 4.9e-324;
  md["inf"] = std::numeric_limits<double>::infinity();
  md["negzero"] = -0.0;
  md["whole"] = 2.0;  // a double that looks like an integer stays a double
  md["empty"] = std::string();
  md["unicode key é ✓"] = std::string("Rosace de Lausanne — vitrail\nline two");
  md["long"] = std::string(100000, 'x');
  md[""] = std::string("empty key");
  md["warning"] = std::string("under-determined: P <= nu");
  saveLtm(t, dir.file("md.exr"));
  const Ltm r = loadLtm(dir.file("md.exr"));
  ASSERT_EQ(r.metadata().size(), md.size());
  for (const auto& [k, v] : md) {
    ASSERT_TRUE(r.metadata().count(k)) << k;
    const MetaValue& w = r.metadata().at(k);
    ASSERT_EQ(v.index(), w.index()) << k;
    if (const double* d = std::get_if<double>(&v)) EXPECT_EQ(std::memcmp(d, &std::get<double>(w), 8), 0) << k;
    else EXPECT_EQ(v, w) << k;
  }
  // A key that cannot be an attribute name is refused before anything is written.
  md[std::string(300, 'k')] = std::int64_t(1);
  EXPECT_THROW(saveLtm(t, dir.file("bad.exr")), InvalidArgument);
  EXPECT_EQ(dir.entries(), std::vector<std::string>{"md.exr"});
}

TEST(LtmFile, CropGeometryReproducesAnchors) {
  for (const BandGeometry& g :
       {BandGeometry({12, 8}, {6, 4}, 3), BandGeometry({7, 5}, {3, 11}, 3), BandGeometry({3, 3}, {2, 2}, 3),
        BandGeometry({4, 3}, {10, 9}, 5), BandGeometry({64, 64}, {128, 128}, 9), BandGeometry({100, 30}, {300, 7}, 3),
        BandGeometry({33, 17}, {22, 51}, 9), BandGeometry({10, 8}, {7, 6}, 5, Affine2{{0.5, 0.25, 0.125, -0.125, 0.75, 0.5}}),
        BandGeometry({6, 6}, {5, 5}, 3, Affine2{{1.0, 0.0, -4.0, 0.0, 1.0, 3.0}})})
    for (int y0 = 0; y0 < g.camera().height; y0 += 3)
      for (int x0 = 0; x0 < g.camera().width; x0 += 2) {
        const int w = std::min(5, g.camera().width - x0), h = std::min(4, g.camera().height - y0);
        const BandGeometry c = cropGeometry(g, x0, y0, w, h);
        EXPECT_EQ(c.light(), g.light());
        EXPECT_EQ(c.window(), g.window());
        for (int y = 0; y < h; ++y)
          for (int x = 0; x < w; ++x) {
            ASSERT_EQ(c.anchor(x, y), g.anchor(x + x0, y + y0)) << g.describe() << " at " << x0 << "," << y0;
            const auto p = c.lightPosition(x, y), q = g.lightPosition(x + x0, y + y0);
            EXPECT_NEAR(p[0], q[0], 1e-5);
            EXPECT_NEAR(p[1], q[1], 1e-5);
          }
      }
  EXPECT_THROW(cropGeometry(BandGeometry({4, 4}, {4, 4}, 3), 2, 0, 3, 1), OutOfRange);
  EXPECT_THROW(cropGeometry(BandGeometry({4, 4}, {4, 4}, 3), 0, 0, 0, 1), OutOfRange);
}

TEST(LtmFile, RegionReadsEqualTheSameRegionOfAWholeRead) {
  TempDir dir;
  std::mt19937 rng(5);
  int n = 0;
  for (const BandGeometry& g : {BandGeometry({23, 17}, {11, 9}, 3), BandGeometry({16, 12}, {40, 30}, 5),
                                BandGeometry({10, 8}, {7, 6}, 5, Affine2{{0.5, 0.25, 0.125, -0.125, 0.75, 0.5}})})
    for (bool coded : {false, true}) {
      const int C = 3;
      const Coupling cp = n % 2 ? Coupling::Coupled : Coupling::PerChannel;
      const Ltm t = coded ? randomCoded(g.withWindow(g.window() + 2), C, cp, randomAtoms(19, g.window(), rng), 5, rng)
                          : randomBanded(g, C, cp, rng);
      const std::string path = dir.file("r" + std::to_string(n++) + ".exr");
      LtmFileOptions o;
      o.mosaicTile = 8;  // several tiles even for these small LTMs
      o.codeTile = 4;
      saveLtm(t, path, o);
      const Ltm whole = loadLtm(path);
      const Ltm wholeBand = whole.decode();
      const BandGeometry& G = t.geometry();
      const Image l = randomLight(G, C, rng);
      const Image lit = relight(whole, l.view());
      const int W = G.camera().width, H = G.camera().height;
      const std::vector<std::array<int, 4>> regions = {
          {0, 0, W, H}, {0, 0, 1, 1}, {W - 1, H - 1, 1, 1}, {0, H - 3, W, 3}, {W - 5, 0, 5, H}, {3, 2, 6, 5},
          {W / 2, H / 2, W - W / 2, H - H / 2}, {1, 1, W - 2, H - 2}};
      for (const auto& [x0, y0, w, h] : regions) {
        const Ltm r = loadLtmRegion(path, x0, y0, w, h);
        ASSERT_EQ(r.kind(), t.kind());
        EXPECT_EQ(r.geometry().camera(), (Size2{w, h}));
        EXPECT_EQ(r.geometry().light(), G.light());
        EXPECT_EQ(std::get<std::int64_t>(r.metadata().at("region_x0")), x0);
        EXPECT_EQ(std::get<std::int64_t>(r.metadata().at("region_y0")), y0);
        ASSERT_TRUE(sameBits(r.decode().band(), cropBand(wholeBand, x0, y0, w, h)))
            << G.describe() << " region " << x0 << "," << y0 << " " << w << "x" << h;
        if (coded) {
          // The codes themselves: the same terms, row for row.
          for (int y = 0; y < h; ++y)
            for (int x = 0; x < w; ++x)
              for (int c = 0; c < C; ++c)
                for (int s = 0; s < r.slots(); ++s) {
                  const std::size_t a = r.rowIndex(x, y, c, s), b = whole.rowIndex(x + x0, y + y0, c, s);
                  ASSERT_EQ(r.termsEnd(a) - r.termsBegin(a), whole.termsEnd(b) - whole.termsBegin(b));
                  for (int e = 0; e < r.termsEnd(a) - r.termsBegin(a); ++e) {
                    const CodeTerm &p = r.termsBegin(a)[e], &q = whole.termsBegin(b)[e];
                    ASSERT_TRUE(p.atom == q.atom && p.dx == q.dx && p.dy == q.dy && p.weight == q.weight);
                  }
                }
          EXPECT_EQ(r.atomSet()->atoms, whole.atomSet()->atoms);
        }
        // Same anchors: relighting the crop gives the same pixels as cropping the relit image.
        const Image rl = relight(r, l.view());
        for (int y = 0; y < h; ++y)
          for (int x = 0; x < w; ++x)
            for (int c = 0; c < C; ++c) ASSERT_EQ(rl.at(y, x, c), lit.at(y + y0, x + x0, c));
      }
      EXPECT_THROW(loadLtmRegion(path, W - 1, 0, 2, 1), OutOfRange);
      EXPECT_THROW(loadLtmRegion(path, 0, 0, 0, 1), OutOfRange);
      EXPECT_THROW(loadLtmRegion(path, -1, 0, 1, 1), OutOfRange);
    }
}

TEST(LtmFile, RegionReadsTouchOnlyTheTilesNeeded) {
  TempDir dir;
  std::mt19937 rng(6);
  const BandGeometry g({96, 96}, {48, 48}, 9);
  const Ltm banded = randomBanded(g, 3, Coupling::PerChannel, rng);
  saveLtm(banded, dir.file("b.exr"));
  const Ltm coded = randomCoded(g, 3, Coupling::PerChannel, randomAtoms(64, 9, rng), 6, rng);
  LtmFileOptions o;
  o.codeTile = 16;
  saveLtm(coded, dir.file("c.exr"), o);
  for (const char* name : {"b.exr", "c.exr"}) {
    const std::uint64_t size = fs::file_size(dir.file(name));
    loadLtm(dir.file(name));
    const std::uint64_t whole = detail::bytesReadByLastLoad();
    EXPECT_GE(whole, size * 9 / 10) << name;
    loadLtmRegion(dir.file(name), 40, 40, 8, 8);
    const std::uint64_t part = detail::bytesReadByLastLoad();
    std::printf("[ info ] %s: %llu bytes, whole read %llu, 8x8 region read %llu\n", name,
                (unsigned long long)size, (unsigned long long)whole, (unsigned long long)part);
    EXPECT_LT(part, size / 10) << name;
  }
}

TEST(LtmFile, InspectReadsHeadersOnly) {
  TempDir dir;
  std::mt19937 rng(7);
  const BandGeometry g({32, 24}, {16, 12}, 5, Affine2{{0.5, 0, 0.25, 0, 0.5, 0}});
  Ltm t = randomCoded(g, 3, Coupling::Coupled, randomAtoms(10, 3, rng), 4, rng);
  t.metadata()["method"] = std::string("eq12");
  t.metadata()["color_space"] = std::string("ACEScg");
  saveLtm(t, dir.file("c.exr"));
  const LtmFileInfo info = inspectLtm(dir.file("c.exr"));
  EXPECT_LT(detail::bytesReadByLastLoad(), info.fileBytes / 2);
  EXPECT_EQ(info.kind, "coded");
  EXPECT_EQ(info.formatVersion, kLtmFormatVersion);
  ASSERT_TRUE(info.geometry.has_value());
  EXPECT_EQ(*info.geometry, g);
  EXPECT_EQ(info.channels, 3);
  EXPECT_EQ(info.coupling, Coupling::Coupled);
  EXPECT_EQ(info.atomCount, 10);
  EXPECT_EQ(info.atomWindow, 3);
  EXPECT_EQ(info.shift, 1);
  EXPECT_EQ(info.terms, t.terms().size());
  EXPECT_EQ(info.colorSpace, "ACEScg");
  EXPECT_EQ(info.units, "relative transmittance");
  EXPECT_EQ(info.metadata, t.metadata());
  EXPECT_EQ(std::get<std::int64_t>(info.attributes.at("vitrail:window")), 5);
  EXPECT_TRUE(info.attributes.count("vitrail:cameraToLight"));
  ASSERT_EQ(info.parts.size(), 2u);
  EXPECT_EQ(info.parts[0].name, "codes");
  EXPECT_EQ(info.parts[0].type, "deeptile");
  EXPECT_EQ(info.parts[0].size, (Size2{32, 24}));
  EXPECT_EQ(info.parts[1].name, "dictionary");
  EXPECT_EQ(info.parts[1].size, (Size2{12, 9}));  // 10 atoms of 3x3 on a grid of 4 columns, 3 rows
  std::uint64_t sum = info.headerBytes;
  for (const auto& p : info.parts) sum += p.bytes;
  EXPECT_EQ(sum, info.fileBytes);

  const Ltm b = randomBanded(BandGeometry({8, 4}, {8, 4}, 3), 1, Coupling::PerChannel, rng);
  saveLtm(b, dir.file("b.exr"));
  const LtmFileInfo bi = inspectLtm(dir.file("b.exr"));
  EXPECT_EQ(bi.kind, "banded");
  ASSERT_EQ(bi.parts.size(), 1u);
  EXPECT_EQ(bi.parts[0].name, "band");
  EXPECT_EQ(bi.parts[0].size, (Size2{24, 12}));
  EXPECT_EQ(bi.parts[0].channels, std::vector<std::string>{"Y:float"});
  EXPECT_EQ(bi.colorSpace, "Linear Rec.709");
}

TEST(LtmFile, SavesAreAtomic) {
  TempDir dir;
  std::mt19937 rng(8);
  const Ltm t = randomBanded(BandGeometry({20, 20}, {10, 10}, 5), 3, Coupling::PerChannel, rng);
  const Ltm c = randomCoded(BandGeometry({20, 20}, {10, 10}, 5), 3, Coupling::PerChannel, randomAtoms(8, 3, rng), 4, rng);
  const std::string path = dir.file("ltm.exr");
  saveLtm(c, path);
  const std::int64_t codedSize = std::int64_t(fs::file_size(path));
  saveLtm(t, path);
  const std::string before = readBytes(path);
  for (const Ltm* ltm : {&t, &c}) {
    const std::int64_t size = ltm == &t ? std::int64_t(before.size()) : codedSize;
    // Fail at every stage: the header, the tiles, the offset tables written last.
    for (std::int64_t at : {std::int64_t(0), std::int64_t(10), std::int64_t(500), size / 2, size - 100, size - 1}) {
      detail::setWriteFaultForTesting(at);
      EXPECT_THROW(saveLtm(*ltm, path), IoError) << "fault at " << at;
      detail::setWriteFaultForTesting(-1);
      EXPECT_EQ(dir.entries(), std::vector<std::string>{"ltm.exr"}) << "fault at " << at;
      EXPECT_TRUE(readBytes(path) == before) << "fault at " << at;
    }
  }
  detail::setWriteFaultForTesting(-1);
  EXPECT_THROW(saveLtm(t, dir.file("missing/dir/ltm.exr")), IoError);
  EXPECT_THROW(saveLtm(t, dir.path.string()), IoError);
  EXPECT_THROW(saveLtm(Ltm(), dir.file("empty.exr")), InvalidArgument);
  if (::geteuid() != 0) {  // root ignores permissions
    fs::create_directory(dir.path / "ro");
    fs::permissions(dir.path / "ro", fs::perms::owner_read | fs::perms::owner_exec);
    EXPECT_THROW(saveLtm(t, dir.file("ro/ltm.exr")), IoError);
    fs::permissions(dir.path / "ro", fs::perms::owner_all);
    EXPECT_TRUE(fs::is_empty(dir.path / "ro"));
    fs::remove(dir.path / "ro");
  }
  EXPECT_EQ(dir.entries(), std::vector<std::string>{"ltm.exr"});
  // And a successful overwrite replaces the file whole.
  saveLtm(c, path);
  expectSameCodes(c, loadLtm(path));
  EXPECT_EQ(dir.entries(), std::vector<std::string>{"ltm.exr"});
}

TEST(LtmFile, UnreadableFilesGiveIoError) {
  TempDir dir;
  EXPECT_THROW(loadLtm(dir.file("nope.exr")), IoError);
  EXPECT_THROW(loadLtm(dir.path.string()), IoError);
  EXPECT_THROW(inspectLtm(dir.file("nope.exr")), IoError);
  try {
    loadLtm(dir.file("nope.exr"));
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("nope.exr"), std::string::npos);
  }
}

namespace {

/// Replaces the first occurrence of `from` by `to` (same length) in `data`.
std::string patched(std::string data, const std::string& from, const std::string& to) {
  const auto at = data.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) data.replace(at, from.size(), to);
  return data;
}

/// The 4 value bytes of int attribute `name`.
std::string withInt(std::string data, const std::string& name, std::int32_t v) {
  const std::string key = name + std::string("\0int\0", 5);
  const auto at = data.find(key);
  EXPECT_NE(at, std::string::npos) << name;
  if (at != std::string::npos) std::memcpy(&data[at + key.size() + 4], &v, 4);
  return data;
}

/// Overwrites the value of string attribute `name` (same length).
std::string withString(std::string data, const std::string& name, const std::string& value) {
  const std::string key = name + std::string("\0string\0", 8);
  const auto at = data.find(key);
  EXPECT_NE(at, std::string::npos) << name;
  if (at != std::string::npos) {
    std::int32_t size = 0;
    std::memcpy(&size, &data[at + key.size()], 4);
    EXPECT_GE(size, std::int32_t(value.size()));
    data.replace(at + key.size() + 4, value.size(), value);
  }
  return data;
}

/// Loads with every reader; only FormatError may come out.
void expectFormatError(const std::string& path, const std::string& what) {
  EXPECT_THROW(loadLtm(path), FormatError) << what;
  EXPECT_THROW(loadLtmRegion(path, 0, 0, 1, 1), FormatError) << what;
  try {
    loadLtm(path);
  } catch (const FormatError& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  } catch (...) {
  }
}

/// Either a valid LTM or FormatError: a flipped byte may land in a weight and still decode.
int loadOrFormatError(const std::string& path) {
  int errors = 0;
  for (int reader = 0; reader < 4; ++reader) {
    try {
      if (reader == 0) loadLtm(path);
      else if (reader == 1) loadLtmRegion(path, 1, 1, 2, 2);
      else if (reader == 2) inspectLtm(path);
      else loadDictionaryExr(path);
    } catch (const FormatError&) {
      ++errors;
    } catch (const std::exception& e) {
      ADD_FAILURE() << path << ": reader " << reader << " threw a non-FormatError: " << e.what();
    }
  }
  return errors;
}

}  // namespace

TEST(LtmFile, MalformedFilesGiveFormatError) {
  TempDir dir;
  std::mt19937 rng(9);
  const Ltm b = randomBanded(BandGeometry({12, 10}, {6, 5}, 3), 3, Coupling::PerChannel, rng);
  const Ltm c = randomCoded(BandGeometry({12, 10}, {6, 5}, 5), 3, Coupling::PerChannel, randomAtoms(12, 3, rng), 4, rng);
  LtmFileOptions o;
  o.mosaicTile = 9;
  o.codeTile = 4;
  saveLtm(b, dir.file("b.exr"), o);
  saveLtm(c, dir.file("c.exr"), o);
  const std::string bytesB = readBytes(dir.file("b.exr")), bytesC = readBytes(dir.file("c.exr"));
  const std::string bad = dir.file("bad.exr");

  // Attribute edits: first caught by the header checksum, then (check skipped) by the
  // consistency checks behind it.
  for (bool skip : {false, true}) {
  detail::setSkipHeaderChecksumForTesting(skip);
  for (const std::string* src : {&bytesB, &bytesC}) {
    // Truncated anywhere: inside the magic, the headers, the offset tables, the tiles.
    for (std::size_t cut : {std::size_t(0), std::size_t(3), std::size_t(7), std::size_t(8), std::size_t(100),
                            std::size_t(400), src->size() / 3, src->size() / 2, src->size() - 200, src->size() - 1}) {
      writeBytes(bad, src->substr(0, cut));
      expectFormatError(bad, "truncated at " + std::to_string(cut));
    }
    writeBytes(bad, "\x76\x2f\x31\x02" + src->substr(4));
    expectFormatError(bad, "wrong magic");
    writeBytes(bad, "P6\n4 4\n255\n" + std::string(48, '\x7f'));
    expectFormatError(bad, "a PPM");
    writeBytes(bad, withInt(*src, "vitrail:formatVersion", kLtmFormatVersion + 1));
    expectFormatError(bad, "formatVersion 3");
    writeBytes(bad, withInt(*src, "vitrail:formatVersion", 0));
    expectFormatError(bad, "formatVersion 0");
    writeBytes(bad, patched(*src, "vitrail:formatVersion", "vitrail:formatVersioN"));
    expectFormatError(bad, "no formatVersion (a plain EXR)");
    writeBytes(bad, patched(*src, "vitrail:window", "vitrail:wiNdow"));
    expectFormatError(bad, "missing window");
    writeBytes(bad, patched(*src, "vitrail:channels", "vitrail:chaNnels"));
    expectFormatError(bad, "missing channels");
    writeBytes(bad, withInt(*src, "vitrail:cameraWidth", 13));
    expectFormatError(bad, "camera width disagrees with the data window");
    writeBytes(bad, withInt(*src, "vitrail:cameraHeight", 0));
    expectFormatError(bad, "zero camera height");
    writeBytes(bad, withInt(*src, "vitrail:window", 4));
    expectFormatError(bad, "even window");
    writeBytes(bad, withInt(*src, "vitrail:channels", 1));
    expectFormatError(bad, "channels disagree with the channel list");
    writeBytes(bad, withInt(*src, "vitrail:lightWidth", 0));
    expectFormatError(bad, "zero light width");
  }
  writeBytes(bad, withString(bytesB, "vitrail:kind", "bandex"));
  expectFormatError(bad, "unknown kind");
  writeBytes(bad, withString(bytesB, "vitrail:kind", "coded\0"));
  expectFormatError(bad, "banded file claiming to be coded");
  writeBytes(bad, withString(bytesC, "vitrail:kind", "bande"));
  expectFormatError(bad, "coded file claiming to be banded (wrong length kind)");
  writeBytes(bad, withInt(bytesC, "vitrail:atomCount", 11));
  expectFormatError(bad, "atom count disagrees");
  writeBytes(bad, withInt(bytesC, "vitrail:termCount", 3));
  EXPECT_THROW(loadLtm(bad), FormatError) << "term count disagrees";
  writeBytes(bad, withInt(bytesC, "vitrail:atomWindow", 5));
  expectFormatError(bad, "atom window disagrees");
  writeBytes(bad, withInt(bytesC, "vitrail:maxShift", 2));
  expectFormatError(bad, "shift disagrees");
  writeBytes(bad, withInt(bytesC, "chunkCount", 1 << 30));
  expectFormatError(bad, "huge chunk count");
  EXPECT_THROW(loadDictionaryExr(dir.file("b.exr")), FormatError);
  }
  detail::setSkipHeaderChecksumForTesting(false);

  // Random byte flips: never a crash, never another exception; most are caught.
  std::uniform_int_distribution<int> byte(0, 255);
  int caught = 0, runs = 0;
  for (const std::string* src : {&bytesB, &bytesC})
    for (int trial = 0; trial < 150; ++trial, ++runs) {
      std::string data = *src;
      std::uniform_int_distribution<std::size_t> pos(0, data.size() - 1);
      const int flips = 1 + trial % 4;
      for (int f = 0; f < flips; ++f) data[pos(rng)] = char(byte(rng));
      writeBytes(bad, data);
      caught += loadOrFormatError(bad) > 0;
    }
  std::printf("[ info ] %d of %d corrupted files rejected (the others decoded to valid LTMs)\n", caught, runs);
}

// Version 1 stored atom k itself as HALF (K ≤ 2048) and the weights as FLOAT. A version-2 file
// with UINT atoms (K > 1024) and FLOAT weights has exactly that layout: marked version 1 it must
// load the same. Marked version 1, a file with HALF (1024 + k) atoms must be refused, not misread.
TEST(LtmFile, Version1CodedFilesStillLoad) {
  TempDir dir;
  std::mt19937 rng(12);
  const BandGeometry g({6, 5}, {3, 3}, 5);
  const Ltm wide = randomCoded(g, 3, Coupling::PerChannel, randomAtoms(1100, 3, rng), 4, rng);
  const Ltm small = randomCoded(g, 3, Coupling::PerChannel, randomAtoms(12, 3, rng), 4, rng);
  saveLtm(wide, dir.file("wide.exr"));
  saveLtm(small, dir.file("small.exr"));
  EXPECT_EQ(inspectLtm(dir.file("wide.exr")).formatVersion, kLtmFormatVersion);
  detail::setSkipHeaderChecksumForTesting(true);  // the version is signed like every attribute
  writeBytes(dir.file("v1.exr"), withInt(readBytes(dir.file("wide.exr")), "vitrail:formatVersion", 1));
  writeBytes(dir.file("bad.exr"), withInt(readBytes(dir.file("small.exr")), "vitrail:formatVersion", 1));
  EXPECT_EQ(inspectLtm(dir.file("v1.exr")).formatVersion, 1);
  expectSameCodes(wide, loadLtm(dir.file("v1.exr")));
  EXPECT_THROW(loadLtm(dir.file("bad.exr")), FormatError);
  detail::setSkipHeaderChecksumForTesting(false);
}

// A streamed header that promises half weights refuses a strip whose weight is not one (it
// would be lost), naming the pixel.
TEST(LtmFile, StreamedHalfWeightsRefuseOtherWeights) {
  TempDir dir;
  std::mt19937 rng(13);
  const BandGeometry g({8, 6}, {4, 3}, 5);
  Ltm c = randomCoded(g, 1, Coupling::PerChannel, randomAtoms(12, 3, rng), 3, rng);
  std::vector<CodeTerm> terms = c.terms();
  for (CodeTerm& t : terms) t.weight = std::ldexp(std::round(std::ldexp(t.weight, 10)), -10);  // k / 1024: halves
  const Ltm half = Ltm::fromCodes(g, 1, c.atomSet(), c.rowStarts(), terms);
  LtmStreamHeader header = streamHeaderOf(half);
  ASSERT_TRUE(header.halfWeights);
  const auto stripsOf = [&](const Ltm& src) {
    return [&src, g](int y0, int y1) {
      std::vector<std::uint64_t> rs{0};
      std::vector<CodeTerm> t;
      for (int y = y0; y < y1; ++y)
        for (int x = 0; x < g.camera().width; ++x) {
          const std::size_t r = src.rowIndex(x, y, 0);
          t.insert(t.end(), src.termsBegin(r), src.termsEnd(r));
          rs.push_back(t.size());
        }
      return Ltm::fromCodes(cropGeometry(g, 0, y0, g.camera().width, y1 - y0), 1, src.atomSet(), rs, t);
    };
  };
  saveLtmStreamed(header, stripsOf(half), dir.file("half.exr"));
  expectSameCodes(half, loadLtm(dir.file("half.exr")));
  EXPECT_THROW(saveLtmStreamed(header, stripsOf(c), dir.file("float.exr")), InvalidArgument);
  EXPECT_FALSE(std::filesystem::exists(dir.file("float.exr")));
}

TEST(LtmFile, CodedFileIsAtMostAnEighthOfTheFloatBand) {
  TempDir dir;
  std::mt19937 rng(10);
  // The paper's shape: nu = 81 (9x9 atoms, shifts of up to one cell in an 11x11 window),
  // K = 1024, C = 3; random codes (incompressible weights and atom indices: a worst case).
  const BandGeometry g({128, 128}, {64, 64}, 11);
  const double px = double(g.cameraPixels());
  const double band9 = 3.0 * 81 * 4;  // float32 band of 9x9 windows, bytes per pixel
  for (const auto& [terms, exactly] : {std::pair<int, bool>{8, false}, {8, true}, {4, true}, {2, true}}) {
    const Ltm c = randomCoded(g, 3, Coupling::PerChannel, randomAtoms(1024, 9, rng), terms, rng, exactly);
    saveLtm(c, dir.file("c.exr"));
    const LtmFileInfo info = inspectLtm(dir.file("c.exr"));
    const double perTerm = double(info.parts[0].bytes) / double(c.terms().size());
    const double file = double(info.fileBytes) / px;
    std::printf("[ info ] coded, %s %d terms/row (%.2f/pixel): 'codes' %.2f bytes/term, file %.1f bytes/pixel = "
                "%.3f of the %.0f-byte float32 9x9 band\n",
                exactly ? "exactly" : "0 to", terms, double(c.terms().size()) / px, perTerm, file, file / band9, band9);
    // At most 8 terms a row (uniform 0..8, 4 on average): within 1/8 of the band. Exactly 8 random
    // terms cost about 4.7 bytes each in entropy alone (3 for a float mantissa, 1.25 for one of
    // 1024 atoms, 0.4 for the shifts), so that case only has to stay under 1/5.
    EXPECT_LE(file, band9 / (exactly && terms == 8 ? 5 : 8)) << terms;
  }
}

TEST(LtmFile, DictionaryRoundTrip) {
  TempDir dir;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<float> atoms(37 * 81);
  for (float& v : atoms) v = u(rng) < 0.4f ? 0.f : u(rng);
  for (int k = 0; k < 37; ++k) atoms[k * 81 + 40] += 1.f;
  Dictionary d = Dictionary::fromAtoms(9, atoms, {{"material", std::string("Chartres blue")}, {"K", std::int64_t(37)}});
  for (int e = 1; e <= 3; ++e) {
    LearningRecord r;
    r.epoch = e;
    r.samples = 1000 * e;
    r.objective = 1.0 / 3.0 / e;
    r.updated = 0.1 / e;
    r.lambda = std::nextafter(0.5, 1.0);
    r.l1 = 1e-300;
    r.nonZeros = 4.25;
    r.snrDb = -std::numeric_limits<double>::infinity();
    r.reseeded = e - 1;
    r.seconds = 1.5e-9 * e;
    d.history().push_back(r);
  }
  saveDictionaryExr(d, dir.file("d.exr"));
  const Dictionary r = loadDictionaryExr(dir.file("d.exr"));
  EXPECT_EQ(r.size(), 37);
  EXPECT_EQ(r.window(), 9);
  EXPECT_EQ(r.metadata(), d.metadata());
  ASSERT_EQ(r.history().size(), 3u);
  int differing = 0;
  for (std::size_t i = 0; i < atoms.size(); ++i) {
    EXPECT_NEAR(r.atoms()[i], d.atoms()[i], 1e-7f);
    differing += r.atoms()[i] != d.atoms()[i];
  }
  std::printf("[ info ] %d of %zu atom weights differ in the last bit after Dictionary::fromAtoms renormalises\n",
              differing, atoms.size());
  for (int e = 0; e < 3; ++e) {
    const LearningRecord &a = d.history()[e], &b = r.history()[e];
    EXPECT_EQ(a.epoch, b.epoch);
    EXPECT_EQ(a.samples, b.samples);
    EXPECT_EQ(a.objective, b.objective);
    EXPECT_EQ(a.updated, b.updated);
    EXPECT_EQ(a.lambda, b.lambda);
    EXPECT_EQ(a.l1, b.l1);
    EXPECT_EQ(a.nonZeros, b.nonZeros);
    EXPECT_EQ(a.snrDb, b.snrDb);
    EXPECT_EQ(a.reseeded, b.reseeded);
    EXPECT_EQ(a.seconds, b.seconds);
  }
  const LtmFileInfo info = inspectLtm(dir.file("d.exr"));
  EXPECT_EQ(info.kind, "dictionary");
  EXPECT_EQ(info.atomCount, 37);
  EXPECT_EQ(info.atomWindow, 9);
  EXPECT_THROW(loadLtm(dir.file("d.exr")), FormatError);
  // The dictionary part of a coded LTM file reads as a dictionary too.
  const Ltm c = randomCoded(BandGeometry({4, 4}, {4, 4}, 3), 1, Coupling::PerChannel, randomAtoms(5, 3, rng), 2, rng);
  saveLtm(c, dir.file("c.exr"));
  EXPECT_EQ(loadDictionaryExr(dir.file("c.exr")).size(), 5);
}
