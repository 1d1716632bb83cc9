// SPDX-License-Identifier: Apache-2.0
// Bindings of recovery/tiled.h: tile_geometry, recover_tiled (the local scheduler) and TiledJob
// (its phases, which vitrail.distributed spreads over Dask workers). Both take the options as
// keywords, read here once with the library's defaults; python/vitrail/tiled.py documents them.
#include <cmath>
#include <memory>

#include "../common.h"
#include "../model/stack_source.h"
#include "vitrail/recovery/tiled.h"

namespace vitrail::python {

namespace {

/// Keyword options taken one by one; whatever is left over is refused by `finish()`.
class Keywords {
 public:
  Keywords(const py::kwargs& kw, const char* who) : kw_(py::dict(kw)), who_(who) {}
  bool has(const char* name) const { return kw_.contains(name) && !kw_[name].is_none(); }
  template <class T>
  T take(const char* name, T fallback) {
    if (!kw_.contains(name)) return fallback;
    py::object v = kw_.attr("pop")(name);
    if (v.is_none()) return fallback;
    try {
      return v.cast<T>();
    } catch (const py::cast_error&) {
      throw py::type_error(detail::concat(who_, ": ", name, " cannot be ", std::string(py::repr(v))));
    }
  }
  py::object takeObject(const char* name, py::object fallback) {
    if (!kw_.contains(name)) return fallback;
    return kw_.attr("pop")(name);
  }
  void finish() const {
    if (py::len(kw_) == 0) return;
    std::string names;
    for (auto item : kw_) names += (names.empty() ? "'" : ", '") + py::str(item.first).cast<std::string>() + "'";
    throw py::type_error(detail::concat(who_, ": unexpected keyword argument(s) ", names));
  }

 private:
  py::dict kw_;
  const char* who_;
};

/// The options of a tiled recovery from its keywords (see vitrail.recover_tiled).
TiledRecoveryOptions tiledOptions(const std::string& output, Keywords& kw, const char* who) {
  TiledRecoveryOptions opt;
  opt.output = output;
  opt.scratch = kw.take<std::string>("scratch", opt.scratch);
  opt.tile = kw.take<int>("tile", opt.tile);
  opt.resume = kw.take<bool>("resume", opt.resume);
  opt.threads = kw.take<int>("threads", opt.threads);
  const std::string method = kw.take<std::string>("method", "banded");
  py::object dictionary = kw.takeObject("dictionary", py::none());
  if (method == "banded") {
    opt.method = TiledMethod::Banded;
    opt.banded.tolerance = kw.take<double>("tolerance", opt.banded.tolerance);
    opt.banded.warmStart = kw.take<bool>("warm_start", opt.banded.warmStart);
    opt.banded.saturation = parseSaturation(kw.takeObject("saturation", py::str("auto")), who);
    if (!dictionary.is_none())
      throw py::value_error(detail::concat(who, ": method='banded' takes no dictionary (did you mean method='sparse'?)"));
  } else if (method == "sparse") {
    SparseRecoveryOptions& s = opt.sparse;
    opt.method = TiledMethod::Sparse;
    if (dictionary.is_none()) throw py::value_error(detail::concat(who, ": method='sparse' needs a dictionary"));
    opt.dictionary = std::make_shared<Dictionary>(dictionary.cast<const Dictionary&>());
    s.tolerance = kw.take<double>("tolerance", s.tolerance);
    s.warmStart = kw.take<bool>("warm_start", s.warmStart);
    s.saturation = parseSaturation(kw.takeObject("saturation", py::str("auto")), who);
    parseMu(kw.takeObject("mu", py::str("auto")), s, who);
    s.shift = kw.take<int>("shift", s.shift);
    parseShiftMode(kw.take<std::string>("shift_mode", "auto"), s, who);
    s.coupled = kw.take<bool>("coupled", s.coupled);
    s.muScale = kw.take<double>("mu_scale", s.muScale);
    s.prune = kw.take<bool>("prune", s.prune);
    s.pruning.significance = kw.take<double>("prune_significance", s.pruning.significance);
    s.pruning.maxRssIncrease = kw.take<double>("prune_max_rss_increase", s.pruning.maxRssIncrease);
    s.pruning.maxTerms = kw.take<int>("max_terms", s.pruning.maxTerms);
    s.pruning.weightBits = parseWeightBits(kw.takeObject("weight_bits", py::str("auto")), who);
  } else {
    throw py::value_error(detail::concat(who, ": method must be 'banded' or 'sparse', got '", method, "'"));
  }
  opt.file.compression = exrCompressionFromName(kw.take<std::string>("compression", "zip"));
  opt.file.colorSpace = kw.take<std::string>("color_space", opt.file.colorSpace);
  opt.file.units = kw.take<std::string>("units", opt.file.units);
  return opt;
}

py::dict resultDict(const TiledRecoveryResult& r) {
  py::dict d;
  d["path"] = r.path;
  d["tiles"] = r.tiles;
  d["tiles_computed"] = r.tilesComputed;
  d["tiles_reused"] = r.tilesReused;
  d["tiles_corrupt"] = r.tilesCorrupt;
  d["first_pass_tiles_computed"] = r.firstPassComputed;
  d["first_pass_tiles_reused"] = r.firstPassReused;
  d["rows_capped"] = r.rowsCapped;
  d["metadata"] = metadataDict(r.metadata);
  return d;
}

TiledJob::Pass passArg(const std::string& name) {
  if (name == "first") return TiledJob::Pass::First;
  if (name == "final") return TiledJob::Pass::Final;
  throw py::value_error("TiledJob: pass must be 'first' or 'final', got '" + name + "'");
}

/// A TiledJob with the sources it reads kept alive beside it.
struct BoundTiledJob {
  SourceArg observations, illuminations;
  std::unique_ptr<TiledJob> job;
  TiledJob& get() {
    if (!job) throw py::value_error("TiledJob: the job was closed");
    return *job;
  }
};

}  // namespace

void bindRecoveryTiled(py::module_& m) {
  m.def(
      "tile_geometry",
      [](const BandGeometry& g, int x, int y, int width, int height, int margin) {
        const TileGeometry t = tileGeometry(g, Region{x, y, width, height}, margin);
        py::dict d;
        d["camera"] = py::make_tuple(t.camera.x, t.camera.y, t.camera.width, t.camera.height);
        d["light"] = py::make_tuple(t.light.x, t.light.y, t.light.width, t.light.height);
        d["geometry"] = t.geometry;
        return d;
      },
      py::arg("geometry"), py::arg("x"), py::arg("y"), py::arg("width"), py::arg("height"), py::arg("margin") = 0,
      R"doc(The geometry a tiled recovery gives camera tile (x, y, width, height): a dict with 'light', the
light crop (x, y, width, height) its windows need (widened by margin = delta of eq. 11, clipped to the
light plane), and 'geometry', an affine BandGeometry taking tile pixel (i, j) to the crop exactly where
`geometry` takes pixel (i + x, j + y).)doc");

  m.def(
      "recover_tiled",
      [](py::object observations, py::object illuminations, const BandGeometry& g, const std::string& output,
         py::kwargs kwargs) {
        Keywords kw(kwargs, "recover_tiled");
        PyProgress cb(kw.takeObject("progress", py::none()));
        TiledRecoveryOptions opt = tiledOptions(output, kw, "recover_tiled");
        kw.finish();
        SourceArg ys = toSource(observations, "recover_tiled: observations");
        SourceArg ls = toSource(illuminations, "recover_tiled: illuminations");
        opt.progress = cb.get();
        return resultDict(runWithProgress(cb, [&] { return recoverTiled(*ys.get(), *ls.get(), g, opt); }));
      },
      py::arg("observations"), py::arg("illuminations"), py::arg("geometry"), py::arg("output"),
      R"doc(Tiled, out-of-core recovery into an LTM file, resumable (see vitrail.recover_tiled).)doc");

  py::class_<BoundTiledJob>(m, "TiledJob", R"doc(The phases of a tiled recovery (recovery/tiled.h), for a
scheduler that spreads tiles over processes: role='owner' checks the arguments, locks the scratch
directory and writes the job descriptor; role='worker' (another process sharing the scratch directory)
refuses unless the descriptor on disk is its own. Same keywords as recover_tiled.)doc")
      .def(py::init([](py::object observations, py::object illuminations, const BandGeometry& g,
                       const std::string& output, const std::string& role, py::kwargs kwargs) {
             Keywords kw(kwargs, "TiledJob");
             TiledRecoveryOptions opt = tiledOptions(output, kw, "recover_tiled");
             kw.finish();
             TiledJob::Role r;
             if (role == "owner") r = TiledJob::Role::Owner;
             else if (role == "worker") r = TiledJob::Role::Worker;
             else throw py::value_error("TiledJob: role must be 'owner' or 'worker', got '" + role + "'");
             auto b = std::make_unique<BoundTiledJob>();
             b->observations = toSource(observations, "recover_tiled: observations");
             b->illuminations = toSource(illuminations, "recover_tiled: illuminations");
             py::gil_scoped_release release;  // the descriptor reads every frame
             b->job = std::make_unique<TiledJob>(*b->observations.get(), *b->illuminations.get(), g, opt, r);
             return b;
           }),
           py::arg("observations"), py::arg("illuminations"), py::arg("geometry"), py::arg("output"),
           py::arg("role") = "owner")
      .def_property_readonly("tiles", [](BoundTiledJob& b) { return b.get().tiles(); })
      .def_property_readonly("passes",
                             [](BoundTiledJob& b) {
                               std::vector<std::string> out;
                               for (auto p : b.get().passes()) out.push_back(p == TiledJob::Pass::First ? "first" : "final");
                               return out;
                             })
      .def_property_readonly("scratch", [](BoundTiledJob& b) { return b.get().scratch(); })
      .def_property_readonly("descriptor", [](BoundTiledJob& b) { return b.get().descriptor(); })
      .def_property_readonly("corrupt_tiles", [](BoundTiledJob& b) { return b.get().corruptTiles(); })
      .def("tile_region",
           [](BoundTiledJob& b, int t) {
             const Region r = b.get().tileRegion(t);
             return py::make_tuple(r.x, r.y, r.width, r.height);
           },
           py::arg("tile"), "Camera region (x, y, width, height) of tile `tile`.")
      .def("is_finished",
           [](BoundTiledJob& b, const std::string& pass, int t) {
             TiledJob& job = b.get();
             py::gil_scoped_release release;
             return job.isFinished(passArg(pass), t);
           },
           py::arg("pass_"), py::arg("tile"),
           "Whether the tile's scratch file of the pass exists and verifies (a corrupt one is removed).")
      .def("compute_tile",
           [](BoundTiledJob& b, const std::string& pass, int t, py::object progress) {
             TiledJob& job = b.get();
             PyProgress cb(progress);
             runWithProgress(cb, [&] {
               job.computeTile(passArg(pass), t, cb.get());
               return 0;
             });
           },
           py::arg("pass_"), py::arg("tile"), py::arg("progress") = py::none(),
           "Reads the tile's regions, solves it and writes its scratch file of the pass (atomically).")
      .def("mu_bounds",
           [](BoundTiledJob& b) {
             TiledJob& job = b.get();
             py::gil_scoped_release release;
             return job.muBounds();
           },
           "mu='auto': the cap of each channel, from every first-pass tile (exact 99th percentile).")
      .def("set_mu_bounds", [](BoundTiledJob& b, std::vector<double> v) { b.get().setMuBounds(std::move(v)); },
           py::arg("bounds"))
      .def("write_file",
           [](BoundTiledJob& b, py::object progress) {
             TiledJob& job = b.get();
             PyProgress cb(progress);
             return resultDict(runWithProgress(cb, [&] { return job.writeFile(cb.get()); }));
           },
           py::arg("progress") = py::none(),
           "Owner: streams the file from the finished tiles, then removes the scratch directory.")
      .def("close", [](BoundTiledJob& b) { b.job.reset(); },
           "Releases the job (the owner's scratch lock) now rather than when collected.")
      .def("__enter__", [](py::object self) { return self; })
      .def("__exit__", [](BoundTiledJob& b, py::args) { b.job.reset(); });
}

}  // namespace vitrail::python
