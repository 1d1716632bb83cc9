// Tiled, out-of-core recovery: tile geometries reproduce the full windows, the streamed file
// writer writes saveLtm's bytes, tiled results equal whole-image ones, resume reuses tiles.
#include <gtest/gtest.h>

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>

#include "temp_dir.h"
#include "vitrail/io/ltm_file.h"
#include "vitrail/learning/dictionary.h"
#include "vitrail/recovery/tiled.h"
#include "vitrail/simulate/noise.h"
#include "vitrail/simulate/patterns.h"

using namespace vitrail;
namespace fs = std::filesystem;

namespace {

// Scratch directories named after this file's tests.
struct TempDir : vitrail::testing::TempDir {
  TempDir() : vitrail::testing::TempDir("vitrail-tiled") {}
};

std::string readBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// Random non-negative banded LTM (structural zeros kept at 0).
Ltm randomBanded(const BandGeometry& g, int C, std::mt19937& rng) {
  Ltm t = Ltm::zeros(g, C);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  for (int y = 0; y < g.camera().height; ++y)
    for (int x = 0; x < g.camera().width; ++x)
      for (int c = 0; c < C; ++c) {
        float* w = t.weights(x, y, c);
        for (int k = 0; k < g.nu(); ++k) w[k] = u(rng) < 0.5f ? u(rng) / g.nu() : 0.f;
      }
  clearStructuralZeros(t);
  return t;
}

/// Checks that `tg` reproduces every window of `g` on its tile and that its crop holds
/// exactly the on-plane cells of every window widened by `margin`.
void expectSameWindows(const BandGeometry& g, const TileGeometry& tg, int margin) {
  const int h = g.halfWindow() + margin;
  for (int y = 0; y < tg.camera.height; ++y)
    for (int x = 0; x < tg.camera.width; ++x) {
      const Anchor full = g.anchor(x + tg.camera.x, y + tg.camera.y);
      const Anchor local = tg.geometry.anchor(x, y);
      ASSERT_EQ(local.x + tg.light.x, full.x) << "pixel " << x + tg.camera.x << ", " << y + tg.camera.y;
      ASSERT_EQ(local.y + tg.light.y, full.y);
      for (int i = -h; i <= h; ++i)
        for (int j = -h; j <= h; ++j) {
          const int u = full.x + j, v = full.y + i;
          const bool onPlane = u >= 0 && v >= 0 && u < g.light().width && v < g.light().height;
          const int lu = local.x + j, lv = local.y + i;
          const bool inCrop = lu >= 0 && lv >= 0 && lu < tg.light.width && lv < tg.light.height;
          ASSERT_EQ(onPlane, inCrop) << "cell (" << i << ", " << j << ") of pixel (" << x << ", " << y << ")";
        }
    }
}

}  // namespace

TEST(TileGeometry, WindowsEqualTheFullGeometrysForDefaultAndAffineMaps) {
  // Ratios whose exact light positions hit integers (4/3, 2) and ones that do not; an affine
  // map with shear and an offset that puts some windows off the plane.
  const std::vector<BandGeometry> geometries = {
      BandGeometry({45, 31}, {60, 23}, 5), BandGeometry({37, 29}, {74, 58}, 3), BandGeometry({50, 40}, {17, 13}, 7),
      BandGeometry({33, 27}, {40, 30}, 5, Affine2{{0.9, 0.13, -3.2, -0.07, 1.1, 2.5}})};
  for (const BandGeometry& g : geometries)
    for (int tile : {7, 16})
      for (int margin : {0, 2})
        for (int ty = 0; ty * tile < g.camera().height; ++ty)
          for (int tx = 0; tx * tile < g.camera().width; ++tx) {
            const Region r{tx * tile, ty * tile, std::min(tile, g.camera().width - tx * tile),
                           std::min(tile, g.camera().height - ty * tile)};
            const TileGeometry tg = tileGeometry(g, r, margin);
            EXPECT_EQ(tg.camera, r);
            EXPECT_GE(tg.light.x, 0);
            EXPECT_LE(tg.light.x + tg.light.width, g.light().width);
            expectSameWindows(g, tg, margin);
          }
  EXPECT_THROW(tileGeometry(geometries[0], Region{40, 0, 10, 5}), OutOfRange);
}

TEST(TileGeometry, WindowsOffThePlaneGetAOnePixelCrop) {
  const BandGeometry g({8, 8}, {10, 10}, 3, Affine2{{1, 0, 100, 0, 1, 0}});
  const TileGeometry tg = tileGeometry(g, Region{0, 0, 8, 8}, 1);
  EXPECT_EQ(tg.light.width, 1);
  EXPECT_EQ(tg.light.height, 1);
  expectSameWindows(g, tg, 1);
}

TEST(LtmStreamed, WritesTheBytesSaveLtmWritesForBandedAndCodedLtms) {
  TempDir dir;
  std::mt19937 rng(7);
  const BandGeometry g({23, 19}, {12, 10}, 5);
  const Ltm banded = randomBanded(g, 3, rng);
  // A coded LTM: random codes over 4 atoms of 3x3, shifts up to 1.
  auto atoms = std::make_shared<AtomSet>();
  atoms->count = 4;
  atoms->window = 3;
  atoms->atoms.assign(4 * 9, 1.f / 9);
  std::vector<std::uint64_t> rs{0};
  std::vector<CodeTerm> terms;
  std::uniform_int_distribution<int> n(0, 3), k(0, 3), s(-1, 1);
  for (std::int64_t row = 0; row < g.cameraPixels() * 3; ++row) {
    for (int t = n(rng); t > 0; --t) terms.push_back(CodeTerm{std::uint16_t(k(rng)), std::int8_t(s(rng)), std::int8_t(s(rng)), 0.25f * t});
    rs.push_back(terms.size());
  }
  const Ltm coded = Ltm::fromCodes(g, 3, atoms, rs, terms);
  for (const Ltm* ltm : {&banded, &coded}) {
    Ltm withMeta = *ltm;
    withMeta.metadata()["method"] = std::string("test");
    withMeta.metadata()["solves"] = std::int64_t(12);
    LtmFileOptions o;
    o.codeTile = 8;
    saveLtm(withMeta, dir.file("whole.exr"), o);
    int calls = 0;
    const LtmStripSource strips = [&](int y0, int y1) {
      ++calls;
      const BandGeometry sg = cropGeometry(g, 0, y0, g.camera().width, y1 - y0);
      if (ltm->kind() == LtmKind::Banded) {
        const std::size_t per = std::size_t(g.camera().width) * 3 * g.nu();
        return Ltm::fromBand(sg, 3, std::vector<float>(ltm->band().begin() + std::ptrdiff_t(per * y0),
                                                       ltm->band().begin() + std::ptrdiff_t(per * y1)));
      }
      const std::size_t r0 = ltm->rowIndex(0, y0, 0), r1 = ltm->rowIndex(0, y1 - 1, 0) + std::size_t(g.camera().width) * 3;
      std::vector<std::uint64_t> srs;
      for (std::size_t r = r0; r <= r1; ++r) srs.push_back(ltm->rowStarts()[r] - ltm->rowStarts()[r0]);
      return Ltm::fromCodes(sg, 3, atoms,
                            srs, std::vector<CodeTerm>(ltm->terms().begin() + std::ptrdiff_t(ltm->rowStarts()[r0]),
                                                       ltm->terms().begin() + std::ptrdiff_t(ltm->rowStarts()[r1])));
    };
    saveLtmStreamed(streamHeaderOf(withMeta), strips, dir.file("streamed.exr"), o);
    EXPECT_GT(calls, 1) << "the writer must ask for strips, not the whole LTM";
    EXPECT_EQ(readBytes(dir.file("whole.exr")), readBytes(dir.file("streamed.exr")));

    // A strip of the wrong size is refused, and no file is left under the name.
    const LtmStripSource bad = [&](int y0, int y1) { return strips(y0, std::max(y0 + 1, y1 - 1)); };
    EXPECT_THROW(saveLtmStreamed(streamHeaderOf(withMeta), bad, dir.file("bad.exr"), o), InvalidArgument);
    EXPECT_FALSE(fs::exists(dir.file("bad.exr")));
    // A header announcing another term count is refused at the end.
    if (ltm->kind() == LtmKind::Coded) {
      LtmStreamHeader h = streamHeaderOf(withMeta);
      h.terms += 1;
      EXPECT_THROW(saveLtmStreamed(h, strips, dir.file("bad.exr"), o), InvalidArgument);
      EXPECT_FALSE(fs::exists(dir.file("bad.exr")));
    }
  }
  for (const auto& e : fs::directory_iterator(dir.path))
    EXPECT_EQ(e.path().filename().string().find(".tmp"), std::string::npos) << "temporary left: " << e.path();
}

TEST(RecoverTiled, BandedEqualsWholeImageAndResumes) {
  TempDir dir;
  std::mt19937 rng(3);
  const BandGeometry g({26, 21}, {13, 11}, 3);
  const Ltm truth = randomBanded(g, 2, rng);
  const ImageStack L = makePatterns(PatternKind::Gaussian, 20, g.light(), 1, 11);
  NoiseModel noise;
  noise.level = 0.01;
  const ImageStack Y = observe(truth, L.view(), noise, 1);
  const Ltm whole = recoverBanded(Y.view(), L.view(), g);
  const MemoryStackSource ys(Y.view()), ls(L.view());

  TiledRecoveryOptions o;
  o.output = dir.file("t.exr");
  o.tile = 8;
  o.threads = 1;
  // Cancel after the second tile: finished tiles stay, nothing under the output name.
  double last = 0;
  o.progress = [&](double f) {
    EXPECT_GE(f, last - 1e-12);
    last = f;
    return f < 2.5 / 13;  // 12 tiles and the file
  };
  EXPECT_THROW(recoverTiled(ys, ls, g, o), Cancelled);
  EXPECT_FALSE(fs::exists(o.output));
  o.progress = nullptr;
  const TiledRecoveryResult r = recoverTiled(ys, ls, g, o);
  EXPECT_EQ(r.tiles, 12);
  EXPECT_EQ(r.tilesReused, 2);
  EXPECT_EQ(r.tilesReused + r.tilesComputed, 12);
  EXPECT_FALSE(fs::exists(o.output + ".partial")) << "scratch must go once the file is in place";

  const Ltm tiled = loadLtm(o.output);
  ASSERT_EQ(tiled.band().size(), whole.band().size());
  double maxDiff = 0, maxW = 0;
  for (std::size_t i = 0; i < whole.band().size(); ++i) {
    maxDiff = std::max(maxDiff, double(std::abs(tiled.band()[i] - whole.band()[i])));
    maxW = std::max(maxW, double(std::abs(whole.band()[i])));
  }
  EXPECT_LE(maxDiff, 1e-5 * maxW);
  EXPECT_EQ(std::get<std::int64_t>(tiled.metadata().at("solves")), std::get<std::int64_t>(whole.metadata().at("solves")));
  EXPECT_EQ(std::get<std::string>(tiled.metadata().at("method")), "eq7-nnls");

  // An uninterrupted run writes the same bytes.
  TiledRecoveryOptions o2 = o;
  o2.output = dir.file("u.exr");
  const TiledRecoveryResult r2 = recoverTiled(ys, ls, g, o2);
  EXPECT_EQ(r2.tilesComputed, 12);
  EXPECT_EQ(readBytes(o.output), readBytes(o2.output));
}

TEST(RecoverTiled, RefusesAnotherJobsScratchUnlessToldToStartOver) {
  TempDir dir;
  std::mt19937 rng(5);
  const BandGeometry g({12, 12}, {6, 6}, 3);
  const Ltm truth = randomBanded(g, 1, rng);
  const ImageStack L = makePatterns(PatternKind::Uniform, 15, g.light(), 1, 2);
  const ImageStack Y = observe(truth, L.view(), NoiseModel{}, 1);
  const MemoryStackSource ys(Y.view()), ls(L.view());
  TiledRecoveryOptions o;
  o.output = dir.file("t.exr");
  o.tile = 4;
  o.progress = [](double f) { return f < 0.3; };
  EXPECT_THROW(recoverTiled(ys, ls, g, o), Cancelled);
  o.progress = nullptr;
  o.banded.tolerance = 1e-9;  // another job
  try {
    recoverTiled(ys, ls, g, o);
    ADD_FAILURE() << "a scratch directory of another job was reused";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("another job"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("tolerance"), std::string::npos) << e.what();
  }
  o.resume = false;
  const TiledRecoveryResult r = recoverTiled(ys, ls, g, o);
  EXPECT_EQ(r.tilesComputed, 9);
  EXPECT_EQ(r.tilesReused, 0);
  EXPECT_TRUE(fs::exists(o.output));
}

TEST(RecoverSparse, SolveOnlySolvesTheRowsItNamesAsAFullRunDoes) {
  // What a tiled job's second pass relies on: the named rows equal a run over every row (warm
  // starts aside: unique minimisers, K = 4 < P), the others stay empty, bad masks are refused.
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(0.05f, 1.f);
  std::vector<float> atoms(4 * 9);
  for (float& a : atoms) a = u(rng) * u(rng);
  const Dictionary dict = Dictionary::fromAtoms(3, atoms);
  const BandGeometry g({12, 10}, {6, 5}, 3);
  Ltm truth = Ltm::zeros(g, 2);
  for (int y = 0; y < 10; ++y)
    for (int x = 0; x < 12; ++x)
      for (int c = 0; c < 2; ++c) {
        float* w = truth.weights(x, y, c);
        for (int m = 0; m < 9; ++m) w[m] = u(rng) * dict.atom((x + y + c) % 4)[m];
      }
  clearStructuralZeros(truth);
  const ImageStack L = makePatterns(PatternKind::Uniform, 20, g.light(), 1, 2);
  const ImageStack Y = observe(truth, L.view(), NoiseModel{}, 1);
  SparseRecoveryOptions so;
  so.muRule = MuRule::PerPixel;
  so.muMap = Image(10, 12, 2);
  std::fill(so.muMap.data(), so.muMap.data() + 10 * 12 * 2, 0.6f);
  const Ltm all = recoverSparse(Y.view(), L.view(), g, dict, so);
  so.solveOnly.assign(std::size_t(10 * 12 * 2), 0);
  for (std::size_t row = 0; row < so.solveOnly.size(); row += 7) so.solveOnly[row] = 1;
  const Ltm some = recoverSparse(Y.view(), L.view(), g, dict, so);
  std::int64_t solved = 0;
  for (std::size_t row = 0; row < so.solveOnly.size(); ++row) {
    const auto n = some.termsEnd(row) - some.termsBegin(row);
    if (!so.solveOnly[row]) {
      EXPECT_EQ(n, 0) << "row " << row;
      continue;
    }
    ++solved;
    ASSERT_EQ(n, all.termsEnd(row) - all.termsBegin(row)) << "row " << row;
    for (std::ptrdiff_t e = 0; e < n; ++e) {
      EXPECT_EQ(some.termsBegin(row)[e].atom, all.termsBegin(row)[e].atom);
      EXPECT_NEAR(some.termsBegin(row)[e].weight, all.termsBegin(row)[e].weight, 1e-3f);
    }
  }
  EXPECT_EQ(std::get<std::int64_t>(some.metadata().at("solves")), solved);
  so.solveOnly.resize(5);
  EXPECT_THROW(recoverSparse(Y.view(), L.view(), g, dict, so), InvalidArgument);
  so.solveOnly.assign(std::size_t(10 * 12 * 2), 1);
  so.muRule = MuRule::Auto;
  EXPECT_THROW(recoverSparse(Y.view(), L.view(), g, dict, so), InvalidArgument);
}

TEST(RecoverTiled, SparseAutoMuEqualsWholeImage) {
  // K = 4 atoms of 3x3, P = 24 > K R (joint shifts δ = 1: R = 9 would not be; δ = 0 here and
  // δ = 1 averaged): the minimisers are unique, so tiled and whole-image codes agree to the
  // solvers' tolerance — including the rows that MuRule::Auto caps at the global percentile.
  TempDir dir;
  std::mt19937 rng(9);
  std::uniform_real_distribution<float> u(0.05f, 1.f);
  std::vector<float> atoms(4 * 9);
  for (float& a : atoms) a = u(rng) * u(rng);
  const auto dict = std::make_shared<Dictionary>(Dictionary::fromAtoms(3, atoms));
  const BandGeometry g({20, 18}, {10, 9}, 3);
  Ltm truth = Ltm::zeros(g, 1);
  std::uniform_int_distribution<int> pick(0, 3);
  for (int y = 0; y < 18; ++y)
    for (int x = 0; x < 20; ++x) {
      float* w = truth.weights(x, y, 0);
      for (int t = 0; t < 2; ++t) {
        const int k = pick(rng);
        const float a = (x * 7 + y * 3) % 23 == 0 ? 3.f : u(rng) * 0.5f;  // a few bright outliers
        for (int m = 0; m < 9; ++m) w[m] += a * dict->atom(k)[m];
      }
    }
  clearStructuralZeros(truth);
  const ImageStack L = makePatterns(PatternKind::Uniform, 24, g.light(), 1, 4);
  const ImageStack Y = observe(truth, L.view(), NoiseModel{}, 1);
  const MemoryStackSource ys(Y.view()), ls(L.view());
  for (bool prune : {false, true}) {
    SparseRecoveryOptions so;
    so.prune = prune;
    so.threads = 1;
    const Ltm whole = recoverSparse(Y.view(), L.view(), g, *dict, so).decode();
    TiledRecoveryOptions o;
    o.method = TiledMethod::Sparse;
    o.sparse = so;
    o.dictionary = dict;
    o.tile = 7;
    o.output = dir.file(prune ? "p.exr" : "n.exr");
    const TiledRecoveryResult r = recoverTiled(ys, ls, g, o);
    EXPECT_GT(r.rowsCapped, 0);
    EXPECT_EQ(r.firstPassComputed, r.tiles);
    const Ltm tiled = loadLtm(o.output).decode();
    double maxDiff = 0, maxW = 0;
    for (std::size_t i = 0; i < whole.band().size(); ++i) {
      maxDiff = std::max(maxDiff, double(std::abs(tiled.band()[i] - whole.band()[i])));
      maxW = std::max(maxW, double(std::abs(whole.band()[i])));
    }
    EXPECT_LE(maxDiff, 1e-4 * maxW) << "prune " << prune;
    EXPECT_EQ(std::get<std::string>(loadLtm(o.output).metadata().at("mu_rule")), "auto-first-fit-mass-capped-at-p99");
  }
}
