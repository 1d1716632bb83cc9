// SPDX-License-Identifier: Apache-2.0
// Tiled recovery: the tile grid and its geometry, the phases of a job (TiledJob) and the
// local scheduler (recoverTiled). The scratch format, the job descriptor, the metadata merge
// and the percentile select live in tiled/.
#include "vitrail/recovery/tiled.h"

#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <future>
#include <limits>
#include <sstream>
#include <vector>

#include "tiled/job.h"
#include "tiled/metadata.h"
#include "tiled/radix_select.h"
#include "tiled/scratch.h"
#include "vitrail/model/atomic_file.h"

namespace vitrail {

using namespace tiled_detail;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr const char* kWho = "recover_tiled";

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

std::string directoryOf(const std::string& path) {
  const auto slash = path.find_last_of('/');
  return slash == std::string::npos ? "." : slash == 0 ? "/" : path.substr(0, slash);
}

/// A run killed while writing the file left its temporary (`.<name>.tmp-<pid>-…`, see
/// model/atomic_file.h) beside the output: remove those whose process is gone.
void removeStaleOutputTemporaries(const std::string& output) {
  const auto slash = output.find_last_of('/');
  const std::string dir = directoryOf(output);
  const std::string prefix = "." + (slash == std::string::npos ? output : output.substr(slash + 1)) + ".tmp-";
  for (const std::string& n : listDirectory(dir)) {
    if (n.rfind(prefix, 0) != 0) continue;
    const long pid = std::strtol(n.c_str() + prefix.size(), nullptr, 10);
    if (pid > 0 && pid != long(::getpid()) && ::kill(pid_t(pid), 0) != 0 && errno == ESRCH)
      ::unlink((dir + "/" + n).c_str());
  }
}

/// Whether every sample of a light crop is zero: its windows see no light.
bool isDark(const ImageStack& L) {
  const std::size_t n = std::size_t(L.count()) * L.height() * L.width() * L.channels();
  return std::all_of(L.data(), L.data() + n, [](float v) { return v == 0.f; });
}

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
      if (!g.seesLight(x + t.x, y + t.y)) continue;  // its window reaches no light pixel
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
  if (!g.isAffine()) {
    // Homographies and dense maps crop exactly through integer offsets.
    out.geometry = g.cropped(t.x, t.y, {t.width, t.height}, out.light.x, out.light.y,
                             {out.light.width, out.light.height});
    return out;
  }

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

// ----------------------------------------------------------------------------------------
// TiledJob

struct TiledJob::Impl {
  const StackSource& obs;
  const StackSource& light;
  BandGeometry g;
  TiledRecoveryOptions o;
  Role role;
  bool sparse = false, autoMu = false;
  int C = 0, S = 1, CS = 0, margin = 0, nuOut = 0, threads = 1;
  BandGeometry outGeometry;
  std::shared_ptr<const AtomSet> atoms;
  std::string scratch, job;
  std::unique_ptr<ScratchLock> lock;
  Grid grid;
  std::vector<double> bounds;
  bool haveBounds = false;
  int corrupt = 0;

  Impl(const StackSource& y, const StackSource& l, const BandGeometry& geometry, TiledRecoveryOptions options, Role r)
      : obs(y), light(l), g(geometry), o(std::move(options)), role(r), outGeometry(geometry) {}

  void checkArguments();
  void openScratch();
  std::string tilePath(const char* stage, int t) const {
    return detail::concat(scratch, "/", stage, "-", t / grid.cols, "-", t % grid.cols, ".vtile");
  }
  TileHeader expectHeader(TileKind kind, int t, int nu) const {
    TileHeader h;
    h.kind = kind;
    h.region = grid.region(t);
    h.C = C;
    h.S = S;
    h.nu = nu;
    return h;
  }
  /// A finished tile is one whose file verifies completely; a corrupt one is removed and redone.
  bool finished(const char* stage, int t, TileKind kind, int nu) {
    const std::string path = tilePath(stage, t);
    if (!fileExists(path)) return false;
    TileData data;
    std::string problem;
    const TileHeader want = expectHeader(kind, t, nu);
    if (readTileRows(path, &want, 0, -1, data, problem)) return true;
    ::unlink(path.c_str());
    ++corrupt;
    return false;
  }
  TileData loadTile(const char* stage, int t, TileKind kind, int nu) const {
    TileData data;
    std::string problem;
    const TileHeader want = expectHeader(kind, t, nu);
    const std::string path = tilePath(stage, t);
    if (!readTileRows(path, &want, 0, -1, data, problem))
      throw IoError(detail::concat(kWho, ": scratch tile '", path, "' became unreadable: ", problem));
    return data;
  }
  void writeTile(const char* stage, int t, const TileData& d) const {
    writeFileAtomically(tilePath(stage, t), encodeTile(d), kWho);
  }

  Ltm solveTile(const TileGeometry& tg, const ImageStack& Y, const ImageStack& L, MuRule rule, const Image* muMap,
                double dropBelow, bool prune, const Progress& cb, int innerThreads,
                std::vector<double>* masses = nullptr) const;
  Image cropMu(const Region& r) const;
  TileData toTileData(const Ltm& ltm, const Region& r) const;
  void pruneNegligible(TileData& d) const;
  void computeFirst(int t, const Progress& progress, int readAhead);
  void computeCapped(int t, const Progress& progress);

  // A tile's inputs, and the next tile's read while this one solves (the local scheduler's
  // read-ahead: reads of files or a renderer overlap the solves instead of idling the cores
  // between them). One read at a time, as without read-ahead: the next starts only once this
  // tile's inputs are in hand.
  struct TileInputs {
    ImageStack Y, L;
  };
  TileInputs readInputs(int t) const {
    const Region r = grid.region(t);
    const TileGeometry tg = tileGeometry(g, r, margin);
    TileInputs in;
    in.Y = readRegion(obs, r, threads);
    in.L = readRegion(light, tg.light, threads);
    return in;
  }
  TileInputs takeInputs(int t) {
    if (ahead.valid()) {
      const bool mine = aheadTile == t;
      aheadTile = -1;
      TileInputs in = ahead.get();  // rethrows the read's error, which names file and tile
      if (mine) return in;
    }
    return readInputs(t);
  }
  void startReadAhead(int t) {
    aheadTile = t;
    ahead = std::async(std::launch::async, [this, t] { return readInputs(t); });
  }
  std::future<TileInputs> ahead;  // declared last: destroyed (joined) before what it reads
  int aheadTile = -1;
};

void TiledJob::Impl::checkArguments() {
  // All refused before anything is written.
  require(!o.output.empty(), kWho, ": no output path");
  require(o.tile >= 1 && o.tile <= 65536, kWho, ": tile must be in [1, 65536] camera pixels, got ", o.tile);
  require(obs.frames() >= 1, kWho, ": no observations (P = 0)");
  require(obs.frames() == light.frames(), kWho, ": ", obs.frames(), " observation(s) but ", light.frames(),
          " illumination(s); each observation needs its illumination");
  require(obs.size() == g.camera(), kWho, ": observations are ", obs.size().width, "x", obs.size().height,
          " (W x H) but the geometry's camera is ", g.camera().width, "x", g.camera().height);
  require(light.size() == g.light(), kWho, ": illuminations are ", light.size().width, "x", light.size().height,
          " (W x H) but the geometry's light plane is ", g.light().width, "x", g.light().height);
  require(obs.channels() >= 1, kWho, ": observations have no channel");
  require(light.channels() == obs.channels() || light.channels() == 1, kWho, ": illuminations have ",
          light.channels(), " channel(s) and observations ", obs.channels(),
          "; they must match, or the light must have 1 (white)");
  sparse = o.method == TiledMethod::Sparse;
  C = obs.channels();
  if (sparse) {
    require(o.dictionary && !o.dictionary->empty(), kWho, ": sparse recovery needs a dictionary");
    require(g.window() == o.dictionary->window(), kWho, ": the geometry's window is ", g.window(),
            " but the dictionary's atoms are ", o.dictionary->window(), "x", o.dictionary->window());
    require(o.sparse.shift >= 0 && o.sparse.shift <= 8, kWho, ": shift (delta) must be in [0, 8], got ",
            o.sparse.shift);
    require(!o.sparse.coupled || C == 3, kWho, ": coupled colour (eq. 12) needs 3 channels, got ", C);
    require(!(o.sparse.coupled && o.sparse.muRule == MuRule::Auto), kWho,
            ": coupled colour (eq. 12) with mu='auto' caps each light slot separately, which a tiled run cannot "
            "reproduce; give mu as a number, a per-pixel map or 'unbounded'");
    if (o.sparse.muRule == MuRule::PerPixel)
      require(o.sparse.muMap.width() == g.camera().width && o.sparse.muMap.height() == g.camera().height &&
                  o.sparse.muMap.channels() == C,
              kWho, ": the mu map is ", o.sparse.muMap.width(), "x", o.sparse.muMap.height(), "x",
              o.sparse.muMap.channels(), ", expected ", g.camera().width, "x", g.camera().height, "x", C);
    S = o.sparse.coupled ? C : 1;
    margin = o.sparse.shift;
    outGeometry = g.withWindow(g.window() + 2 * o.sparse.shift);
    atoms = atomSetOf(*o.dictionary);
  }
  autoMu = sparse && o.sparse.muRule == MuRule::Auto;
  CS = C * S;
  nuOut = outGeometry.nu();
  threads = resolveThreads(o.threads);
  scratch = o.scratch.empty() ? o.output + ".partial" : o.scratch;
  grid.tile = o.tile;
  grid.camera = g.camera();
  grid.cols = (g.camera().width + o.tile - 1) / o.tile;
  grid.rows = (g.camera().height + o.tile - 1) / o.tile;
}

void TiledJob::Impl::openScratch() {
  if (role == Role::Worker) {
    // The owner wrote the descriptor; a worker computes tiles only for exactly that job.
    job = jobText(obs, light, g, o, threads);
    std::string onDisk;
    if (!readWhole(scratch + "/job.txt", onDisk))
      throw IoError(detail::concat(kWho, " (worker): cannot read the job descriptor '", scratch,
                                   "/job.txt': the scratch directory must be on storage every worker shares, "
                                   "opened by the client first"));
    if (onDisk != job)
      throw InvalidArgument(detail::concat(kWho, " (worker): this worker's inputs are not the client's (",
                                           firstDifference(onDisk, job),
                                           "); every worker must read the same files as the client"));
    return;
  }
  const std::string dir = directoryOf(o.output);
  struct stat st {};
  if (::stat(dir.c_str(), &st) != 0 || !S_ISDIR(st.st_mode))
    throw IoError(detail::concat(kWho, ": cannot write '", o.output, "': directory '", dir, "' does not exist"));
  removeStaleOutputTemporaries(o.output);
  // The job descriptor reads a little of every frame: a source that fails, fails before any
  // scratch exists.
  job = jobText(obs, light, g, o, threads);
  if (::mkdir(scratch.c_str(), 0777) != 0 && errno != EEXIST)
    throw IoError(detail::concat(kWho, ": cannot create the scratch directory '", scratch, "': ",
                                 std::strerror(errno)));
  lock = std::make_unique<ScratchLock>(scratch);
  std::string previous;
  const bool had = readWhole(scratch + "/job.txt", previous);
  if (had && previous != job) {
    if (o.resume)
      throw InvalidArgument(detail::concat(
          kWho, ": the scratch directory '", scratch, "' holds tiles of another job (", firstDifference(previous, job),
          "); pass resume=false to discard them and start over, or give another scratch directory"));
    removeScratch(scratch, true);
  } else if (!had || !o.resume) {
    removeScratch(scratch, true);
  }
  removeTemporaries(scratch);
  if (!had || previous != job || !o.resume) writeFileAtomically(scratch + "/job.txt", job, kWho);
}

// Tiles whose light crop is dark in every frame: their windows see no light, which a
// whole-image run solves as all-zero rows (the recoveries refuse an all-zero stack outright).
Ltm TiledJob::Impl::solveTile(const TileGeometry& tg, const ImageStack& Y, const ImageStack& L, MuRule rule,
                              const Image* muMap, double dropBelow, bool prune, const Progress& cb,
                              int innerThreads, std::vector<double>* masses) const {
  if (isDark(L)) {
    const BandGeometry tgo = tg.geometry.withWindow(outGeometry.window());
    const Coupling cp = S > 1 ? Coupling::Coupled : Coupling::PerChannel;
    Ltm zero = sparse ? Ltm::fromCodes(tgo, C, atoms,
                                       std::vector<std::uint64_t>(std::size_t(tgo.cameraPixels()) * CS + 1, 0), {}, cp)
                      : Ltm::zeros(tgo, C);
    // Counted over the tiles: a job whose every tile is dark is refused (writeFile).
    zero.metadata()["dark_tiles"] = std::int64_t(1);
    return zero;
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
  return recoverSparse(Y.view(), L.view(), tg.geometry, *o.dictionary, so, masses);
}

Image TiledJob::Impl::cropMu(const Region& r) const {
  Image m(r.height, r.width, C);
  for (int y = 0; y < r.height; ++y)
    for (int x = 0; x < r.width; ++x)
      for (int c = 0; c < C; ++c)
        m.data()[(std::size_t(y) * r.width + x) * C + c] =
            o.sparse.muMap.data()[((std::size_t(y) + r.y) * g.camera().width + x + r.x) * C + c];
  return m;
}

TileData TiledJob::Impl::toTileData(const Ltm& ltm, const Region& r) const {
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
}

// Drops negligible weights of each row exactly as recoverSparse does.
void TiledJob::Impl::pruneNegligible(TileData& d) const {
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
}

// The only pass unless mu is 'auto'; for 'auto' the uncapped fit and its row masses.
void TiledJob::Impl::computeFirst(int t, const Progress& progress, int readAhead) {
  const Region r = grid.region(t);
  const TileGeometry tg = tileGeometry(g, r, margin);
  const TileInputs in = takeInputs(t);
  if (readAhead >= 0) startReadAhead(readAhead);
  const ImageStack& Y = in.Y;
  const ImageStack& L = in.L;
  Image mu;
  if (sparse && o.sparse.muRule == MuRule::PerPixel) mu = cropMu(r);
  // Auto's first pass: the uncapped solves, pruned as they are solved (recoverSparse prunes in
  // its solves' loop; without pruning they are kept raw), and their masses before pruning — the
  // transmittance estimates ranked across tiles. The outlier rows are solved again, capped, in
  // the second pass.
  std::vector<double> masses;
  const Ltm ltm = solveTile(tg, Y, L, autoMu ? MuRule::Unbounded : o.sparse.muRule, &mu,
                            autoMu && !o.sparse.prune ? 0.0 : o.sparse.dropBelow, o.sparse.prune, progress, threads,
                            sparse && autoMu ? &masses : nullptr);
  const TileData d = toTileData(ltm, r);
  if (autoMu) {
    TileData m;
    m.kind = TileKind::Masses;
    m.region = r;
    m.C = C;
    m.S = S;
    m.nu = 1;
    m.mass.assign(std::size_t(r.area()) * CS, 0.0);
    if (!masses.empty()) m.mass = masses;  // a dark tile solves nothing: all zero
    writeTile("mass", t, m);
  }
  writeTile(autoMu ? "p1" : "tile", t, d);
}

// MuRule::Auto's second pass: the outlier rows of the first fit solved again, capped.
void TiledJob::Impl::computeCapped(int t, const Progress& progress) {
  require(haveBounds, kWho, ": the capped pass needs the bounds of mu='auto' (muBounds or setMuBounds)");
  const Region r = grid.region(t);
  TileData d = loadTile("p1", t, TileKind::Codes, nuOut);
  const TileData m = loadTile("mass", t, TileKind::Masses, 1);
  // The outlier rows, solved again with their cap in one recovery over the tile that solves only
  // the outlier pixels (SparseRecoveryOptions::solveOnly): its windows, Grams and warm starts as
  // in the first pass, and one set-up of the solvers per tile instead of one per run of pixels.
  const std::size_t rowsPerTile = std::size_t(r.area()) * CS;
  std::vector<char> only(rowsPerTile, 0);
  Image mu(r.height, r.width, C);
  std::fill(mu.data(), mu.data() + std::size_t(r.area()) * C, float(kInf));
  bool anyOutlier = false;
  for (std::size_t pix = 0; pix < std::size_t(r.area()); ++pix) {
    bool outlier = false;
    for (int k = 0; k < CS; ++k) outlier |= m.mass[pix * CS + k] > bounds[k];
    if (!outlier) continue;
    anyOutlier = true;
    for (int k = 0; k < CS; ++k) only[pix * CS + k] = 1;
    // The cap of channel c: the bound of its outlier slot (per-channel codes: the row's own).
    for (int k = 0; k < CS; ++k)
      if (m.mass[pix * CS + k] > bounds[k]) {
        float& v = mu.data()[pix * C + k / S];
        v = std::min(v, float(bounds[k]));
      }
  }
  if (anyOutlier) {
    const TileGeometry tg = tileGeometry(g, r, margin);
    const ImageStack Y = readRegion(obs, r, threads);
    const ImageStack L = readRegion(light, tg.light, threads);
    SparseRecoveryOptions so = o.sparse;
    so.threads = threads;
    so.progress = progress;
    so.muRule = MuRule::PerPixel;
    so.muMap = mu;
    so.solveOnly = only;
    const Ltm solved = isDark(L) ? Ltm() : recoverSparse(Y.view(), L.view(), tg.geometry, *o.dictionary, so);
    // Rows that were outliers take the capped solve; every other row its first fit (pruned, or
    // raw with its negligible weights dropped).
    if (!o.sparse.prune) pruneNegligible(d);
    MetadataMerger merged;
    merged.add(d.metadata);
    if (!isDark(L)) {
      const Metadata sm = solved.metadata();
      // The capped solves' failures join the tile's count; their other lines (missing frames)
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
          if (jt != merged.md.end()) std::get<std::int64_t>(jt->second) += std::get<std::int64_t>(it->second);
        }
      }
      if (auto it = sm.find("max_kkt_violation"); it != sm.end())
        if (auto jt = merged.md.find("max_kkt_violation"); jt != merged.md.end())
          std::get<double>(jt->second) = std::max(std::get<double>(jt->second), std::get<double>(it->second));
    }
    std::vector<std::uint64_t> rs{0};
    std::vector<CodeTerm> terms;
    for (std::size_t row = 0; row < rowsPerTile; ++row) {
      if (!isDark(L) && m.mass[row] > bounds[row % CS])
        terms.insert(terms.end(), solved.termsBegin(row), solved.termsEnd(row));
      else
        terms.insert(terms.end(), d.terms.begin() + std::ptrdiff_t(d.rowStart[row]),
                     d.terms.begin() + std::ptrdiff_t(d.rowStart[row + 1]));
      rs.push_back(terms.size());
    }
    d.rowStart = std::move(rs);
    d.terms = std::move(terms);
    d.metadata = merged.result();
  } else if (!o.sparse.prune) {
    pruneNegligible(d);
  }
  std::int64_t capped = 0;
  for (std::size_t row = 0; row < m.mass.size(); ++row) capped += m.mass[row] > bounds[row % CS];
  d.metadata["rows_capped"] = capped;
  writeTile("tile", t, d);
}

// ----------------------------------------------------------------------------------------
// The public phases

TiledJob::TiledJob(const StackSource& observations, const StackSource& illuminations, const BandGeometry& geometry,
                   TiledRecoveryOptions options, Role role)
    : impl_(std::make_unique<Impl>(observations, illuminations, geometry, std::move(options), role)) {
  impl_->checkArguments();
  impl_->openScratch();
}

TiledJob::~TiledJob() = default;

int TiledJob::tiles() const { return impl_->grid.count(); }

std::vector<TiledJob::Pass> TiledJob::passes() const {
  if (impl_->autoMu) return {Pass::First, Pass::Final};
  return {Pass::Final};
}

Region TiledJob::tileRegion(int t) const {
  require(t >= 0 && t < tiles(), kWho, ": tile ", t, " is not in [0, ", tiles(), ")");
  return impl_->grid.region(t);
}

const std::string& TiledJob::scratch() const { return impl_->scratch; }
const std::string& TiledJob::descriptor() const { return impl_->job; }
int TiledJob::corruptTiles() const { return impl_->corrupt; }

bool TiledJob::isFinished(Pass pass, int t) {
  (void)tileRegion(t);
  Impl& j = *impl_;
  const TileKind kind = j.sparse ? TileKind::Codes : TileKind::Band;
  if (pass == Pass::First) {
    require(j.autoMu, kWho, ": only mu='auto' has a first pass");
    return j.finished("p1", t, kind, j.nuOut) && j.finished("mass", t, TileKind::Masses, 1);
  }
  return j.finished("tile", t, kind, j.nuOut);
}

void TiledJob::computeTile(Pass pass, int t, const Progress& progress, int readAhead) {
  (void)tileRegion(t);
  if (readAhead >= 0) (void)tileRegion(readAhead);
  Impl& j = *impl_;
  if (pass == Pass::First) {
    require(j.autoMu, kWho, ": only mu='auto' has a first pass");
    j.computeFirst(t, progress, readAhead);
  } else if (j.autoMu) {
    j.computeCapped(t, progress);  // reads only for tiles with outlier rows: no read-ahead
  } else {
    j.computeFirst(t, progress, readAhead);
  }
}

const std::vector<double>& TiledJob::muBounds() {
  Impl& j = *impl_;
  require(j.autoMu, kWho, ": only mu='auto' has bounds");
  if (j.haveBounds) return j.bounds;
  const int T = tiles();
  RadixSelect select(j.CS);
  while (!select.done()) {
    select.begin();
    for (int t = 0; t < T; ++t) {
      const TileData m = j.loadTile("mass", t, TileKind::Masses, 1);
      for (std::size_t row = 0; row < m.mass.size(); ++row) select.add(int(row % j.CS), m.mass[row]);
    }
    select.end();
  }
  j.bounds.assign(std::size_t(j.CS), kInf);
  for (int k = 0; k < j.CS; ++k)
    if (select.counts[std::size_t(k)]) j.bounds[std::size_t(k)] = j.o.sparse.muScale * select.value(k);
  j.haveBounds = true;
  return j.bounds;
}

void TiledJob::setMuBounds(std::vector<double> bounds) {
  Impl& j = *impl_;
  require(j.autoMu, kWho, ": only mu='auto' has bounds");
  require(int(bounds.size()) == j.CS, kWho, ": ", bounds.size(), " bound(s) given, expected ", j.CS);
  j.bounds = std::move(bounds);
  j.haveBounds = true;
}

TiledRecoveryResult TiledJob::writeFile(const Progress& progress) {
  Impl& j = *impl_;
  require(j.role == Role::Owner, kWho, ": only the job's owner writes the file");
  const int T = tiles();
  const bool sparse = j.sparse, autoMu = j.autoMu;
  const int C = j.C, S = j.S, CS = j.CS, nuOut = j.nuOut;
  const BandGeometry& g = j.g;
  const BandGeometry& outGeometry = j.outGeometry;
  const Grid& grid = j.grid;
  const TiledRecoveryOptions& o = j.o;
  const std::shared_ptr<const AtomSet>& atoms = j.atoms;
  const StackSource& obs = j.obs;
  auto tilePath = [&](const char* stage, int t) { return j.tilePath(stage, t); };
  auto loadTile = [&](const char* stage, int t, TileKind kind, int nu) { return j.loadTile(stage, t, kind, nu); };
  auto expectHeader = [&](TileKind kind, int t, int nu) { return j.expectHeader(kind, t, nu); };

  // ---- The file: metadata of every tile combined, then the rows streamed strip by strip.
  MetadataMerger merger;
  std::uint64_t totalTerms = 0;
  for (int t = 0; t < T; ++t) {
    const std::string path = tilePath("tile", t);
    const TileHeader h = readTileHeader(path);
    if (!h.ok) throw IoError(detail::concat(kWho, ": scratch tile '", path, "' is missing or unreadable: ", h.problem));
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
  // A whole-image run refuses a light that is zero everywhere; so does this one.
  const auto darkIt = md.find("dark_tiles");
  require(darkIt == md.end() || std::get<std::int64_t>(darkIt->second) < T, kWho, ": every illumination is zero where the windows look (",
          obs.frames(), " frame(s)): no light reached the glass, so nothing can be recovered");
  if (darkIt != md.end()) md.erase(darkIt);
  std::int64_t rowsCapped = 0;
  if (auto it = md.find("rows_capped"); it != md.end()) {
    rowsCapped = std::get<std::int64_t>(it->second);
    md.erase(it);
  }
  if (autoMu) {
    md["mu_rule"] = std::string("auto-first-fit-mass-capped-at-p99");
    md["rows_capped"] = rowsCapped;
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
    if (progress && !progress(double(y0) / Hc))
      throw Cancelled(detail::concat(kWho, ": cancelled while writing the file (every tile is kept for a resume)"));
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
        const std::string path = tilePath("tile", t);
        std::string problem;
        const TileHeader want = expectHeader(sparse ? TileKind::Codes : TileKind::Band, t, nuOut);
        if (!readTileRows(path, &want, a - ty * grid.tile, b - ty * grid.tile, parts[std::size_t(tx)], problem))
          throw IoError(detail::concat(kWho, ": scratch tile '", path, "' became unreadable: ", problem));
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
  j.lock.reset();
  removeScratch(j.scratch, false);

  TiledRecoveryResult result;
  result.path = o.output;
  result.tiles = T;
  result.rowsCapped = rowsCapped;
  result.metadata = md;
  return result;
}

// ----------------------------------------------------------------------------------------
// The local scheduler: every tile of every pass in turn, in this process.

TiledRecoveryResult recoverTiled(const StackSource& obs, const StackSource& light, const BandGeometry& g,
                                 const TiledRecoveryOptions& o) {
  TiledJob job(obs, light, g, o, TiledJob::Role::Owner);
  const int T = job.tiles();
  const std::vector<TiledJob::Pass> passes = job.passes();
  // Work units for progress: each tile of each pass, plus the file.
  const double total = double(T) * double(passes.size()) + 1;
  double done = 0;
  auto span = [&](double base) -> Progress {
    if (!o.progress) return Progress();
    return [&o, base, total](double f) { return o.progress(std::min(1.0, (base + f) / total)); };
  };
  auto checkpoint = [&] {
    if (o.progress && !o.progress(std::min(1.0, done / total)))
      throw Cancelled(detail::concat(kWho, ": cancelled (finished tiles are kept for a resume)"));
  };
  int computed = 0, reused = 0, firstComputed = 0, firstReused = 0;
  for (const TiledJob::Pass pass : passes) {
    const bool first = pass == TiledJob::Pass::First;
    if (!first && passes.size() > 1) (void)job.muBounds();
    // Passes that read every tile they compute read the next unfinished one while this one solves.
    const bool readsEvery = first || passes.size() == 1;
    const auto nextToCompute = [&](int after) {
      for (int n = after + 1; n < T; ++n)
        if (!job.isFinished(pass, n)) return n;
      return -1;
    };
    int next = readsEvery ? nextToCompute(-1) : -1;
    for (int t = 0; t < T; ++t) {
      checkpoint();
      if (readsEvery ? t != next : job.isFinished(pass, t)) {
        ++(first ? firstReused : reused);
      } else {
        if (readsEvery) next = nextToCompute(t);
        job.computeTile(pass, t, span(done), readsEvery ? next : -1);
        ++(first ? firstComputed : computed);
      }
      done += 1;
    }
  }
  checkpoint();
  TiledRecoveryResult result = job.writeFile(span(done));
  if (o.progress) (void)o.progress(1.0);
  result.tilesComputed = computed;
  result.tilesReused = reused;
  result.tilesCorrupt = job.corruptTiles();
  result.firstPassComputed = firstComputed;
  result.firstPassReused = firstReused;
  result.metadata["tiles_computed"] = std::int64_t(computed);
  result.metadata["tiles_reused"] = std::int64_t(reused);
  result.metadata["tiles_corrupt"] = std::int64_t(result.tilesCorrupt);
  if (passes.size() > 1) {
    result.metadata["first_pass_tiles_computed"] = std::int64_t(firstComputed);
    result.metadata["first_pass_tiles_reused"] = std::int64_t(firstReused);
  }
  return result;
}

}  // namespace vitrail
