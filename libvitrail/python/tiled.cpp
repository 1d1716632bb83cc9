// SPDX-License-Identifier: Apache-2.0
// Bindings of the tiled, out-of-core recovery (recovery/tiled.h) and of StackSource, the
// boundary between recovery and image I/O: numpy stacks, bound C++ sources (io/image_stack.h
// registers its own as subclasses of StackSource) and duck-typed Python objects all serve.
#include <cmath>
#include <memory>

#include "common.h"
#include "vitrail/recovery/tiled.h"

namespace vitrail::python {

namespace {

/// A Python object with `frames`, `size` ((width, height)), `channels` and
/// `read(frame, x, y, width, height) -> (height, width, C)`; `describe(frame)` optional.
class PyObjectSource final : public StackSource {
 public:
  explicit PyObjectSource(py::object obj) : obj_(std::move(obj)) {
    auto value = [&](const char* name) {
      if (!py::hasattr(obj_, name))
        throw py::type_error(std::string("recover_tiled: a stack source needs '") + name +
                             "' (frames, size, channels, read(frame, x, y, width, height))");
      py::object v = obj_.attr(name);
      return PyCallable_Check(v.ptr()) ? v() : v;
    };
    frames_ = value("frames").cast<int>();
    const auto wh = value("size").cast<std::pair<int, int>>();
    size_ = {wh.first, wh.second};
    channels_ = value("channels").cast<int>();
    if (!py::hasattr(obj_, "read")) throw py::type_error("recover_tiled: a stack source needs read(frame, x, y, width, height)");
  }
  ~PyObjectSource() override {
    py::gil_scoped_acquire gil;
    obj_ = py::object();
  }
  int frames() const override { return frames_; }
  Size2 size() const override { return size_; }
  int channels() const override { return channels_; }
  void read(int frame, const Region& r, ImageView out) const override {
    py::gil_scoped_acquire gil;
    py::object got = obj_.attr("read")(frame, r.x, r.y, r.width, r.height);
    FloatArray a = asFloatArray(got, "stack source read()");
    if (a.ndim() != 3 || a.shape(0) != r.height || a.shape(1) != r.width || a.shape(2) != channels_)
      throw InvalidArgument(detail::concat("stack source read(frame=", frame, ", x=", r.x, ", y=", r.y, ", width=",
                                           r.width, ", height=", r.height, ") returned shape ", shapeOf(a),
                                           ", expected (", r.height, ", ", r.width, ", ", channels_, ")"));
    std::copy(a.data(), a.data() + a.size(), out.data);
  }
  std::string describe(int frame) const override {
    py::gil_scoped_acquire gil;
    if (py::hasattr(obj_, "describe")) return py::str(obj_.attr("describe")(frame));
    return detail::concat("frame ", frame);
  }

 private:
  py::object obj_;
  int frames_ = 0, channels_ = 0;
  Size2 size_;
};

/// A numpy stack kept alive while its MemoryStackSource is in use.
struct ArraySource {
  FloatArray array;
  std::unique_ptr<MemoryStackSource> source;
};

/// The StackSource behind a Python argument: a bound source, a numpy stack, or a duck-typed object.
struct SourceArg {
  std::shared_ptr<StackSource> held;
  ArraySource arr;
  const StackSource* get() const { return held ? held.get() : arr.source.get(); }
};

SourceArg toSource(const py::object& obj, const char* what) {
  SourceArg s;
  if (py::isinstance<StackSource>(obj)) {
    s.held = obj.cast<std::shared_ptr<StackSource>>();
  } else if (py::isinstance<py::array>(obj) || py::isinstance<py::list>(obj)) {
    s.arr.array = asFloatArray(obj, what);
    s.arr.source = std::make_unique<MemoryStackSource>(stackView(s.arr.array, what));
  } else {
    s.held = std::make_shared<PyObjectSource>(obj);
  }
  return s;
}

}  // namespace

void bindTiled(py::module_& m) {
  py::class_<StackSource, std::shared_ptr<StackSource>>(m, "StackSource", R"doc(A stack of P images of one size
and channel count, read region by region (the boundary between recovery and image I/O). Subclasses are
provided by the library (file-backed sources); recover_tiled also takes numpy stacks (P, H, W, C) and any
Python object with frames, size ((width, height)), channels and read(frame, x, y, width, height).)doc")
      .def_property_readonly("frames", &StackSource::frames)
      .def_property_readonly("size", [](const StackSource& s) { return std::make_pair(s.size().width, s.size().height); })
      .def_property_readonly("channels", &StackSource::channels)
      .def("describe", &StackSource::describe, py::arg("frame"))
      .def(
          "read",
          [](const StackSource& s, int frame, int x, int y, int width, int height) {
            require(width >= 0 && height >= 0, "StackSource.read: negative region size (", width, ", ", height, ")");
            Image img(height, width, s.channels());
            {
              py::gil_scoped_release release;
              s.read(frame, Region{x, y, width, height},
                     ImageView{img.data(), height, width, s.channels()});
            }
            return toArray(std::move(img));
          },
          py::arg("frame"), py::arg("x"), py::arg("y"), py::arg("width"), py::arg("height"),
          "Region [x, x + width) x [y, y + height) of frame `frame` as a (height, width, C) array "
          "(pixels outside the image are 0).")
      .def("__repr__", [](const StackSource& s) {
        return detail::concat("StackSource(frames=", s.frames(), ", size=", s.size().width, "x", s.size().height,
                              ", channels=", s.channels(), ")");
      });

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
         const std::string& method, py::object dictionary, int tile, bool resume, const std::string& scratch,
         int threads, py::object progress, double tolerance, bool warmStart, py::object mu, int shift,
         const std::string& shiftMode, bool coupled, double muScale, bool prune, double pruneSignificance,
         double pruneMaxRssIncrease, int maxTerms, py::object weightBits, const std::string& compression, const std::string& colorSpace,
         const std::string& units) {
        SourceArg ys = toSource(observations, "recover_tiled: observations");
        SourceArg ls = toSource(illuminations, "recover_tiled: illuminations");
        TiledRecoveryOptions opt;
        opt.output = output;
        opt.scratch = scratch;
        opt.tile = tile;
        opt.resume = resume;
        opt.threads = threads;
        if (method == "banded") {
          opt.method = TiledMethod::Banded;
          opt.banded.tolerance = std::isnan(tolerance) ? 1e-10 : tolerance;
          opt.banded.warmStart = warmStart;
          if (!dictionary.is_none())
            throw py::value_error("recover_tiled: method='banded' takes no dictionary (did you mean method='sparse'?)");
        } else if (method == "sparse") {
          opt.method = TiledMethod::Sparse;
          if (dictionary.is_none()) throw py::value_error("recover_tiled: method='sparse' needs a dictionary");
          opt.dictionary = std::make_shared<Dictionary>(dictionary.cast<const Dictionary&>());
          opt.sparse.tolerance = std::isnan(tolerance) ? 1e-8 : tolerance;
          opt.sparse.warmStart = warmStart;
          parseMu(mu, opt.sparse, "recover_tiled");
          opt.sparse.shift = shift;
          parseShiftMode(shiftMode, opt.sparse, "recover_tiled");
          opt.sparse.coupled = coupled;
          opt.sparse.muScale = muScale;
          opt.sparse.prune = prune;
          opt.sparse.pruning.significance = pruneSignificance;
          opt.sparse.pruning.maxRssIncrease = pruneMaxRssIncrease;
          opt.sparse.pruning.maxTerms = maxTerms;
          opt.sparse.pruning.weightBits = parseWeightBits(weightBits, "recover_tiled");
        } else {
          throw py::value_error("recover_tiled: method must be 'banded' or 'sparse', got '" + method + "'");
        }
        if (compression == "zip") opt.file.compression = ExrCompression::Zip;
        else if (compression == "zips") opt.file.compression = ExrCompression::Zips;
        else if (compression == "piz") opt.file.compression = ExrCompression::Piz;
        else if (compression == "rle") opt.file.compression = ExrCompression::Rle;
        else if (compression == "none") opt.file.compression = ExrCompression::None;
        else throw py::value_error("recover_tiled: compression must be zip, zips, piz, rle or none, got '" + compression + "'");
        opt.file.colorSpace = colorSpace;
        opt.file.units = units;
        PyProgress cb(progress);
        opt.progress = cb.get();
        const TiledRecoveryResult r =
            runWithProgress(cb, [&] { return recoverTiled(*ys.get(), *ls.get(), g, opt); });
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
      },
      py::arg("observations"), py::arg("illuminations"), py::arg("geometry"), py::arg("output"), py::kw_only(),
      py::arg("method") = "banded", py::arg("dictionary") = py::none(), py::arg("tile") = 256,
      py::arg("resume") = true, py::arg("scratch") = "", py::arg("threads") = 0, py::arg("progress") = py::none(),
      py::arg("tolerance") = std::nan(""), py::arg("warm_start") = true, py::arg("mu") = "auto",
      py::arg("shift") = 0, py::arg("shift_mode") = "auto", py::arg("coupled") = false, py::arg("mu_scale") = 1.0,
      py::arg("prune") = SparseRecoveryOptions{}.prune,
      py::arg("prune_significance") = CodePruningOptions{}.significance,
      py::arg("prune_max_rss_increase") = CodePruningOptions{}.maxRssIncrease,
      py::arg("max_terms") = CodePruningOptions{}.maxTerms, py::arg("weight_bits") = "auto",
      py::arg("compression") = "zip", py::arg("color_space") = "", py::arg("units") = "",
      R"doc(Tiled, out-of-core recovery into an LTM file, resumable (see vitrail.recover_tiled).)doc");
}

}  // namespace vitrail::python
