// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Tiled, out-of-core recovery with resume: eq. (7) or eqs. (10)–(12) tile by tile, from
/// stacks read region by region, into an LTM file written strip by strip.
///
/// The camera is cut into `tile × tile` tiles. For each tile the scheduler reads, through the
/// `StackSource`s, only the tile's region of every observation and the light crop its windows
/// need — the bounding box of its windows widened by the shift δ of eq. (11), clipped to the
/// light plane — and solves it with `recoverBanded` or `recoverSparse` on `tileGeometry`: an
/// affine `BandGeometry` taking tile pixel (x, y) to the crop exactly where the full geometry
/// takes pixel (x + x0, y + y0) (same anchors, checked; cells outside the crop are exactly the
/// cells outside the light plane). Rows are anchor-relative, so a tile's result is the same
/// region of a whole-image run, up to solver tolerance: warm starts restart at tile edges.
///
/// **Resume.** Each finished tile is written atomically (temporary, fsync, rename) to the
/// scratch directory (default `<output>.partial/`) as a small raw file with a checksum per
/// camera row and one over its header; the directory also holds `job.txt`, the job descriptor
/// (geometry, method and options, dictionary hash, every frame's size and description, tile
/// size). A run with the same inputs reuses the tiles whose checksums verify (a corrupt one is
/// computed again) and computes the rest; a run over a scratch directory of another job refuses
/// with `InvalidArgument` naming the first difference, unless `resume` is false, which starts
/// over. When every tile exists the LTM file is streamed from the tiles (`saveLtmStreamed`,
/// one strip of file tiles at a time) into `.<name>.tmp-…`, fsynced and renamed over `output`;
/// only then is the scratch directory removed. A run killed at any point (SIGKILL included)
/// leaves no file under the output name and loses no finished tile. The file holds the same
/// bytes whatever the history of kills and resumes (run counts are in the result, not the file).
///
/// **μ for `MuRule::Auto`.** The whole-image rule caps rows whose uncapped mass exceeds
/// `muScale` × the 99th percentile of their channel — a global statistic. Tiled, it is computed
/// exactly as a whole-image run does: pass 1 solves every tile uncapped (kept in scratch, pruned
/// as it is solved when pruning is on, with its row masses before pruning), the percentile per
/// channel is selected exactly by a radix select that streams the masses from scratch (bounded
/// memory), and pass 2 solves again only the outlier rows, capped at the bound, in one recovery
/// over the tile that solves nothing else (`SparseRecoveryOptions::solveOnly`). Coupled (eq. 12) + Auto caps each light slot
/// separately, which one μ per pixel and channel cannot express: refused; give a number, a map
/// or `MuRule::Unbounded` there.
///
/// **Metadata** is a whole-image run's: counts summed over tiles, `max_*` maximised, means
/// weighted by pixels, warnings merged (counts summed), plus `recovery` = "tiled", `tile_size`,
/// `tiles` (and `rows_capped` for Auto); run counts (computed / reused / corrupt tiles) are in
/// the result only, so the file's bytes do not depend on the run's history. Two facts are judged
/// per tile, on its light crop, where a whole-image run judges the whole light: a crop that is
/// dark in every frame is not solved (its rows are zero, as a whole-image run finds, and it adds
/// no solve counts), and `distinct_frames` / `underdetermined` count the frames distinct within
/// the crop (a crop where frames coincide is genuinely under-determined there).
///
/// **Peak memory**, for a tile of A = tile² camera pixels, P frames, C channels (C_l light
/// channels), light crop A_l ≈ (tile · s + w − 1 + 2δ)² (s = light pixels per camera pixel):
/// the tile's stacks 4 P (A C + A_l C_l) bytes, and the next tile's as many while `recoverTiled`
/// reads it ahead, the light again as per-pixel series inside the solver, 4 P A_l C_l, plus one
/// tile of output (banded: 4 A C S ν bytes; coded: ~8 terms per
/// row) and the solvers' per-thread state (ν² doubles a Gram, K columns cached for eq. 10) —
/// independent of the camera size. Writing the file holds one strip of file tiles: W_c × (file
/// tile height) camera pixels of output. `bench/bench_tiled_memory.py` measures peak RSS against
/// this bound and against an in-memory run.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "vitrail/io/ltm_file.h"
#include "vitrail/learning/dictionary.h"
#include "vitrail/model/geometry.h"
#include "vitrail/model/parallel.h"
#include "vitrail/model/stack_source.h"
#include "vitrail/recovery/banded.h"
#include "vitrail/recovery/sparse.h"

namespace vitrail {

/// Which recovery each tile runs.
enum class TiledMethod {
  Banded,  ///< eq. (7), `recoverBanded` with `TiledRecoveryOptions::banded`
  Sparse,  ///< eqs. (10)–(12), `recoverSparse` with `TiledRecoveryOptions::sparse` and `dictionary`
};

/// Options of `recoverTiled`. The `threads` and `progress` members of the method options are
/// ignored: the tiled ones apply.
struct TiledRecoveryOptions {
  TiledMethod method = TiledMethod::Banded;
  BandedRecoveryOptions banded;
  SparseRecoveryOptions sparse;  ///< a `MuRule::PerPixel` map covers the whole camera
  std::shared_ptr<const Dictionary> dictionary;  ///< TiledMethod::Sparse
  int tile = 256;                 ///< tile edge in camera pixels
  std::string output;             ///< the LTM file to write (required)
  std::string scratch;            ///< empty: `<output>.partial`
  bool resume = true;             ///< reuse finished tiles; false: discard any scratch and start over
  int threads = 0;                ///< 0 = every core (within each tile, and for reading)
  Progress progress;              ///< fraction of the whole job; false cancels (finished tiles are kept)
  LtmFileOptions file;            ///< how the final file is written
};

/// What a tiled recovery did.
struct TiledRecoveryResult {
  std::string path;                  ///< the file written
  int tiles = 0;                     ///< tiles in the grid
  int tilesComputed = 0;             ///< final tiles computed by this run
  int tilesReused = 0;               ///< final tiles found finished in scratch (checksums verified)
  int tilesCorrupt = 0;              ///< scratch tiles that failed verification and were computed again
  int firstPassComputed = 0;         ///< MuRule::Auto: uncapped first-pass tiles computed
  int firstPassReused = 0;           ///< MuRule::Auto: first-pass tiles reused
  std::int64_t rowsCapped = 0;       ///< MuRule::Auto: rows of the file solved again capped (outliers)
  Metadata metadata;                 ///< the file's metadata plus the counts above
};

/// A camera tile's geometry: the light crop its windows need and a map onto it.
struct TileGeometry {
  Region camera;          ///< the tile, in camera pixels
  Region light;           ///< the light crop, inside the light plane
  BandGeometry geometry;  ///< tile-local camera → crop-local light, same window
};

/// The geometry of camera tile `tile` of `g` with `margin` extra light pixels around its windows
/// (δ of eq. 11): `light` is the bounding box of the tile's windows widened by `margin`, clipped
/// to the light plane (1×1 if none of them reaches it); `geometry` takes tile pixel (x, y) to
/// the anchor of `g`'s pixel (x + tile.x, y + tile.y) minus (light.x, light.y), for every pixel.
/// \throw OutOfRange if the tile leaves the camera; Error if floating point cannot reproduce the
///        anchors of a pathological affine map.
TileGeometry tileGeometry(const BandGeometry& g, const Region& tile, int margin = 0);

/// The phases of `recoverTiled`, for schedulers that spread its tiles over processes or
/// machines (`vitrail.recover_tiled(client=…)` runs them on Dask distributed).
///
/// One process, the **owner**, opens the job: it checks the arguments, takes the scratch
/// directory's lock, writes the job descriptor `job.txt` (or checks it against the one a killed
/// run left) and, at the end, writes the file. **Workers** — other processes or machines that
/// see the same scratch directory on a shared file system — open the job with the same inputs
/// and options: they take no lock, and refuse (`InvalidArgument` naming the first difference)
/// unless the descriptor on disk is exactly theirs, so a worker that reads other data than the
/// owner cannot add tiles. Each computed tile is written atomically under its final name: a
/// process killed mid-tile loses that tile only, and a tile computed twice (a retried task) is
/// the same bytes, so the file does not depend on who computed what.
///
/// Passes: `Final` alone, or for `MuRule::Auto` `First` (uncapped, with row masses) then
/// `Final`, whose tiles need `muBounds()` — computed by the owner once every first-pass tile is
/// finished, handed to workers with `setMuBounds`.
class TiledJob {
 public:
  enum class Role { Owner, Worker };
  enum class Pass { First, Final };

  /// \throw as recoverTiled for bad arguments or another job's scratch (owner); InvalidArgument
  ///        if a worker's inputs are not the owner's, IoError if it cannot see the scratch.
  TiledJob(const StackSource& observations, const StackSource& illuminations, const BandGeometry& geometry,
           TiledRecoveryOptions options, Role role = Role::Owner);
  ~TiledJob();
  TiledJob(const TiledJob&) = delete;
  TiledJob& operator=(const TiledJob&) = delete;

  int tiles() const;
  std::vector<Pass> passes() const;
  Region tileRegion(int tile) const;
  const std::string& scratch() const;
  /// The job descriptor (what `job.txt` holds).
  const std::string& descriptor() const;

  /// Whether `tile`'s file of `pass` exists and verifies; a corrupt one is removed (counted in
  /// `corruptTiles`) so that it is computed again.
  bool isFinished(Pass pass, int tile);
  /// Reads the tile's regions, solves them and writes the tile's file of `pass`. `progress`
  /// covers this tile; false cancels (\throw Cancelled). `readAhead` ≥ 0: once this tile's
  /// regions are read, that tile's are read in the background (for its own computeTile next;
  /// an error there is raised then) — the local scheduler's overlap of reads and solves.
  void computeTile(Pass pass, int tile, const Progress& progress = {}, int readAhead = -1);
  /// `MuRule::Auto`: the cap of each channel (and light slot), `muScale` × the exact 99th
  /// percentile of the first pass's row masses over the whole camera. Every first-pass tile
  /// must be finished. Computed once, then remembered.
  const std::vector<double>& muBounds();
  /// A worker's bounds, as the owner computed them.
  void setMuBounds(std::vector<double> bounds);
  /// Owner: merges the tiles' metadata, streams the file from the tiles into `options.output`
  /// (atomically), then removes the scratch directory. Every final tile must be finished.
  /// `progress` covers the writing. \throw InvalidArgument if no light reached the glass in
  /// any tile (as a whole-image run refuses).
  TiledRecoveryResult writeFile(const Progress& progress = {});
  /// Scratch tiles that failed verification in `isFinished` (this process).
  int corruptTiles() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Recovers the LTM of `geometry` from `observations` `(P, H_c, W_c, C)` and `illuminations`
/// `(P, H_l, W_l, C or 1)` tile by tile into `options.output` (see file comment), resuming from
/// the scratch directory when it holds finished tiles of the same job.
/// \throw InvalidArgument for mismatched sources, options, or a scratch directory of another
///        job (while `resume`); Cancelled if the progress callback said stop (finished tiles
///        stay in scratch); IoError naming the file; whatever the sources throw.
TiledRecoveryResult recoverTiled(const StackSource& observations, const StackSource& illuminations,
                                 const BandGeometry& geometry, const TiledRecoveryOptions& options);

}  // namespace vitrail
