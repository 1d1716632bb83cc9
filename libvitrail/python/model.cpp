// SPDX-License-Identifier: Apache-2.0
// Bindings of the geometry and LTM model: BandGeometry, Ltm.
#include "common.h"
#include "vitrail/model/geometry.h"
#include "vitrail/model/ltm.h"
#include "vitrail/relight/relight.h"

#include <pybind11/operators.h>

namespace vitrail::python {

namespace {

Size2 toSize(const std::pair<int, int>& wh) { return {wh.first, wh.second}; }

std::vector<py::ssize_t> bandShape(const Ltm& t) {
  const BandGeometry& g = t.geometry();
  std::vector<py::ssize_t> s{g.camera().height, g.camera().width, t.channels()};
  if (t.coupling() == Coupling::Coupled) s.push_back(t.channels());
  s.push_back(g.window());
  s.push_back(g.window());
  return s;
}

}  // namespace

void bindModel(py::module_& m) {
  py::class_<BandGeometry>(m, "BandGeometry", R"doc(
Geometry of a banded light transport matrix.

camera_size and light_size are (width, height). Camera pixel (x, y) has centre (x+0.5, y+0.5)
and maps to the light plane at u = (x+0.5) W_l/W_c, v = (y+0.5) H_l/H_c, unless `affine` — six
numbers (a, b, c, d, e, f) with u = a x + b y + c, v = d x + e y + f — replaces that map. Its
window is the window x window block of light pixels centred on (floor(u), floor(v)); cells
outside the light plane are structural zeros.)doc")
      .def(py::init([](std::pair<int, int> camera, std::pair<int, int> light, int window,
                       std::optional<std::array<double, 6>> affine) {
             if (affine) return BandGeometry(toSize(camera), toSize(light), window, Affine2{*affine});
             return BandGeometry(toSize(camera), toSize(light), window);
           }),
           py::kw_only(), py::arg("camera_size"), py::arg("light_size"), py::arg("window"),
           py::arg("affine") = py::none())
      .def_property_readonly("camera_size", [](const BandGeometry& g) { return std::make_pair(g.camera().width, g.camera().height); })
      .def_property_readonly("light_size", [](const BandGeometry& g) { return std::make_pair(g.light().width, g.light().height); })
      .def_property_readonly("window", &BandGeometry::window)
      .def_property_readonly("nu", &BandGeometry::nu, "Cells per window, window**2.")
      .def_property_readonly("affine", [](const BandGeometry& g) -> py::object {
        if (!g.hasAffine()) return py::none();
        return py::cast(g.mapping().m);
      })
      .def_property_readonly("mapping", [](const BandGeometry& g) { return g.mapping().m; },
                             "The camera-to-light affine map in effect (a, b, c, d, e, f).")
      .def("anchor", [](const BandGeometry& g, int x, int y) { auto a = g.anchor(x, y); return std::make_pair(a.x, a.y); },
           py::arg("x"), py::arg("y"), "Light pixel (column, row) at the centre of camera pixel (x, y)'s window.")
      .def("light_position", [](const BandGeometry& g, int x, int y) { return g.lightPosition(x, y); },
           py::arg("x"), py::arg("y"), "Light-plane position (u, v) of the centre of camera pixel (x, y).")
      .def("cell_inside", [](const BandGeometry& g, int x, int y, int i, int j) {
             return g.cellInside(g.anchor(x, y), i, j);
           }, py::arg("x"), py::arg("y"), py::arg("i"), py::arg("j"),
           "Whether window cell (row i, column j) of camera pixel (x, y) lies on the light plane.")
      .def("with_window", &BandGeometry::withWindow, py::arg("window"))
      .def(py::self == py::self)
      .def(py::self != py::self)
      .def("__repr__", &BandGeometry::describe)
      .def(py::pickle(
          [](const BandGeometry& g) {
            return py::make_tuple(std::make_pair(g.camera().width, g.camera().height),
                                  std::make_pair(g.light().width, g.light().height), g.window(),
                                  g.hasAffine() ? py::cast(g.mapping().m) : py::none());
          },
          [](py::tuple t) {
            auto cam = t[0].cast<std::pair<int, int>>();
            auto light = t[1].cast<std::pair<int, int>>();
            const int w = t[2].cast<int>();
            if (t[3].is_none()) return BandGeometry(toSize(cam), toSize(light), w);
            return BandGeometry(toSize(cam), toSize(light), w, Affine2{t[3].cast<std::array<double, 6>>()});
          }));

  py::enum_<Coupling>(m, "Coupling")
      .value("PER_CHANNEL", Coupling::PerChannel)
      .value("COUPLED", Coupling::Coupled);

  py::class_<Ltm>(m, "Ltm", R"doc(
A banded light transport matrix: for each camera pixel and channel, the weights of its window.

band() is (H_c, W_c, C, w, w) — (H_c, W_c, C, C, w, w) for colour-coupled LTMs (eq. 12) — and
relight(light) computes y = T l for a light image (H_l, W_l, C) or (H_l, W_l, 1).)doc")
      .def_static("from_band", [](py::object band, const BandGeometry& g, bool coupled) {
            FloatArray a = asFloatArray(band, "Ltm.from_band: band");
            const int want = coupled ? 6 : 5;
            if (a.ndim() != want)
              throw py::value_error("Ltm.from_band: band must have shape (H_c, W_c, C, " +
                                    std::string(coupled ? "C, " : "") + "w, w), got " + shapeOf(a));
            const int C = int(a.shape(2));
            const auto H = a.shape(0), W = a.shape(1), w1 = a.shape(want - 2), w2 = a.shape(want - 1);
            if (H != g.camera().height || W != g.camera().width || w1 != g.window() || w2 != g.window() ||
                (coupled && a.shape(3) != C))
              throw py::value_error("Ltm.from_band: band shape " + shapeOf(a) + " does not fit " + g.describe());
            std::vector<float> data(a.data(), a.data() + a.size());
            py::gil_scoped_release release;
            return Ltm::fromBand(g, C, std::move(data), coupled ? Coupling::Coupled : Coupling::PerChannel);
          },
          py::arg("band"), py::arg("geometry"), py::arg("coupled") = false,
          "Builds an LTM from its band (weights on structural zeros must be 0).")
      .def_property_readonly("geometry", &Ltm::geometry)
      .def_property_readonly("channels", &Ltm::channels)
      .def_property_readonly("coupling", &Ltm::coupling)
      .def_property_readonly("kind", [](const Ltm& t) { return t.kind() == LtmKind::Coded ? "coded" : "banded"; })
      .def_static("from_codes", [](py::object atoms, py::object rowStart, py::object atom, py::object dx,
                                   py::object dy, py::object weight, const BandGeometry& g, int channels,
                                   bool coupled) {
            FloatArray a = asFloatArray(atoms, "Ltm.from_codes: atoms");
            if (a.ndim() != 3 || a.shape(1) != a.shape(2))
              throw py::value_error("Ltm.from_codes: atoms must have shape (K, w_d, w_d), got " + shapeOf(a));
            auto set = std::make_shared<AtomSet>();
            set->count = int(a.shape(0));
            set->window = int(a.shape(1));
            set->atoms.assign(a.data(), a.data() + a.size());
            auto rs = py::array_t<std::uint64_t, py::array::c_style | py::array::forcecast>::ensure(rowStart);
            auto ai = py::array_t<int, py::array::c_style | py::array::forcecast>::ensure(atom);
            auto xi = py::array_t<int, py::array::c_style | py::array::forcecast>::ensure(dx);
            auto yi = py::array_t<int, py::array::c_style | py::array::forcecast>::ensure(dy);
            FloatArray wv = asFloatArray(weight, "Ltm.from_codes: weight");
            if (!rs || !ai || !xi || !yi) throw py::type_error("Ltm.from_codes: row_start, atom, dx, dy must be integer arrays");
            const auto n = wv.size();
            if (ai.size() != n || xi.size() != n || yi.size() != n)
              throw py::value_error("Ltm.from_codes: atom, dx, dy and weight must have the same length (got " +
                                    std::to_string(ai.size()) + ", " + std::to_string(xi.size()) + ", " +
                                    std::to_string(yi.size()) + ", " + std::to_string(n) + ")");
            std::vector<CodeTerm> terms(n);
            for (py::ssize_t e = 0; e < n; ++e) {
              const int k = ai.data()[e], sx = xi.data()[e], sy = yi.data()[e];
              if (k < 0 || k > 65535 || std::abs(sx) > 127 || std::abs(sy) > 127)
                throw py::value_error("Ltm.from_codes: term " + std::to_string(e) + " has atom " + std::to_string(k) +
                                      " / shift (" + std::to_string(sx) + ", " + std::to_string(sy) + ") out of range");
              terms[e] = CodeTerm{std::uint16_t(k), std::int8_t(sx), std::int8_t(sy), wv.data()[e]};
            }
            std::vector<std::uint64_t> starts(rs.data(), rs.data() + rs.size());
            py::gil_scoped_release release;
            return Ltm::fromCodes(g, channels, std::move(set), std::move(starts), std::move(terms),
                                  coupled ? Coupling::Coupled : Coupling::PerChannel);
          },
          py::arg("atoms"), py::arg("row_start"), py::arg("atom"), py::arg("dx"), py::arg("dy"), py::arg("weight"),
          py::arg("geometry"), py::arg("channels"), py::arg("coupled") = false,
          "Builds a coded LTM: row r = ((y W_c + x) C + c) S + s has terms row_start[r]:row_start[r+1], each "
          "weight x atom shifted by (dx, dy) cells from the window centre.")
      .def("codes", [](const Ltm& t) {
            if (t.kind() != LtmKind::Coded) throw py::value_error("Ltm.codes: this LTM is banded, not coded");
            const auto& terms = t.terms();
            py::array_t<std::uint64_t> rs(py::ssize_t(t.rowStarts().size()), t.rowStarts().data());
            py::array_t<std::int32_t> atom(py::ssize_t(terms.size())), dx(py::ssize_t(terms.size())),
                dy(py::ssize_t(terms.size()));
            py::array_t<float> wt(py::ssize_t(terms.size()));
            for (std::size_t e = 0; e < terms.size(); ++e) {
              atom.mutable_data()[e] = terms[e].atom;
              dx.mutable_data()[e] = terms[e].dx;
              dy.mutable_data()[e] = terms[e].dy;
              wt.mutable_data()[e] = terms[e].weight;
            }
            py::dict d;
            d["row_start"] = rs;
            d["atom"] = atom;
            d["dx"] = dx;
            d["dy"] = dy;
            d["weight"] = wt;
            const AtomSet& a = t.atoms();
            d["atoms"] = py::array_t<float>({a.count, a.window, a.window}, a.atoms.data());
            return d;
          },
          "The codes of a coded LTM: dict of row_start, atom, dx, dy, weight arrays and the atoms (K, w_d, w_d).")
      .def("decode", [](const Ltm& t) { py::gil_scoped_release r; return t.decode(); },
           "The banded form of this LTM (a copy if it is banded already).")
      .def("band", [](py::object self) {
            const Ltm& t = self.cast<const Ltm&>();
            if (t.kind() == LtmKind::Coded) {
              Ltm d;
              {
                py::gil_scoped_release r;
                d = t.decode();
              }
              std::vector<float> data = d.band();
              return py::array_t<float>(ownArray(std::move(data), bandShape(t)));
            }
            // A read-only view into the LTM's storage: no copy, and the LTM stays alive.
            py::array_t<float> a(bandShape(t), t.band().data(), self);
            py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
            return a;
          },
          "The weights, (H_c, W_c, C, w, w) float32: a read-only view for banded LTMs, decoded for coded ones.")
      .def("relight", [](const Ltm& t, py::object light, int threads) {
            FloatArray a = asFloatArray(light, "Ltm.relight: light");
            ConstImageView v = imageView(a, "Ltm.relight: light");
            Image out;
            {
              py::gil_scoped_release release;
              out = relight(t, v, threads);
            }
            return toArray(std::move(out));
          },
          py::arg("light"), py::arg("threads") = 0,
          "y = T l: relights under a light image (H_l, W_l, C) or (H_l, W_l, 1); returns (H_c, W_c, C).")
      .def("relight_stack", [](const Ltm& t, py::object lights, int threads) {
            FloatArray a = asFloatArray(lights, "Ltm.relight_stack: lights");
            ConstStackView v = stackView(a, "Ltm.relight_stack: lights");
            ImageStack out;
            {
              py::gil_scoped_release release;
              out = relightStack(t, v, threads);
            }
            return toArray(std::move(out));
          },
          py::arg("lights"), py::arg("threads") = 0, "Relights every frame of (P, H_l, W_l, C): returns (P, H_c, W_c, C).")
      .def_property_readonly("metadata", [](const Ltm& t) { return metadataDict(t.metadata()); },
                             "Provenance and diagnostics (method, patterns, flags, warnings).")
      .def("set_metadata", [](Ltm& t, const std::string& key, MetaValue v) { t.metadata()[key] = std::move(v); },
           py::arg("key"), py::arg("value"))
      .def_property(
          "color_space",
          [](const Ltm& t) -> std::string {
            if (!t.colorSpace().empty()) return t.colorSpace();
            const auto it = t.metadata().find("color_space");
            if (it != t.metadata().end())
              if (const auto* s = std::get_if<std::string>(&it->second)) return *s;
            return "Linear Rec.709";  // what a file records when nothing names the space
          },
          [](Ltm& t, const std::string& name) {
            if (name.empty()) throw py::value_error("Ltm.color_space: expected an OCIO colour space name, got ''");
            t.setColorSpace(name);
          },
          "OCIO colour space of the weights: the file's vitrail:colorSpace for a loaded LTM, else the metadata "
          "entry 'color_space', else 'Linear Rec.709'. Saved with the LTM.")
      .def_property_readonly("nonzeros", &Ltm::nonZeros)
      .def_property_readonly("nbytes", &Ltm::bandBytes)
      .def("__repr__", [](const Ltm& t) {
        return "Ltm(" + t.geometry().describe() + ", channels=" + std::to_string(t.channels()) +
               (t.coupling() == Coupling::Coupled ? ", coupled" : "") +
               (t.kind() == LtmKind::Coded ? ", coded, " + std::to_string(t.terms().size()) + " terms" : "") + ")";
      });

  m.def("pack_rgba", [](py::object rgb, py::object alpha, bool bottomUp, py::object out, int threads) {
        FloatArray c = asFloatArray(rgb, "pack_rgba: rgb");
        ConstImageView cv = imageView(c, "pack_rgba: rgb");
        FloatArray a = asFloatArray(alpha, "pack_rgba: alpha");
        if (a.ndim() != 2 || a.shape(0) != cv.height || a.shape(1) != cv.width)
          throw py::value_error("pack_rgba: alpha must be (" + std::to_string(cv.height) + ", " +
                                std::to_string(cv.width) + ") like rgb's first two axes");
        // The output is not zero-filled first: every value is written.
        py::array_t<float> o = out.is_none() ? py::array_t<float>({py::ssize_t(cv.height), py::ssize_t(cv.width),
                                                                    py::ssize_t(4)})
                                             : py::reinterpret_borrow<py::array_t<float>>(out);
        if (!out.is_none() && (!py::isinstance<py::array_t<float>>(out) || !o.writeable() || o.ndim() != 3 ||
                               !(o.flags() & py::array::c_style)))
          throw py::value_error("pack_rgba: out must be a writeable C-contiguous float32 array (H, W, 4)");
        ImageView ov{o.mutable_data(), int(o.shape(0)), int(o.shape(1)), int(o.shape(2))};
        {
          py::gil_scoped_release release;
          packRgba(cv, a.data(), ov, bottomUp, threads);
        }
        return py::object(o);
      },
      py::arg("rgb"), py::arg("alpha"), py::kw_only(), py::arg("bottom_up") = false, py::arg("out") = py::none(),
      py::arg("threads") = 0,
      "(H, W, 4) float32 from rgb (H, W, 3) and alpha (H, W), rows reversed with bottom_up (Blender's order); "
      "into `out` when given.");
}

}  // namespace vitrail::python
