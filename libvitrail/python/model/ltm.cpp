// SPDX-License-Identifier: Apache-2.0
// Bindings of model/ltm.h: Coupling and Ltm (its relighting, file, LOD and prepared-relighting
// methods are added by the bindings of those parts: relight/relight.cpp, io/ltm_file.cpp,
// relight/lod.cpp, relight/prepared.cpp).
#include "../common.h"
#include "vitrail/model/ltm.h"

namespace vitrail::python {

namespace {

std::vector<py::ssize_t> bandShape(const Ltm& t) {
  const BandGeometry& g = t.geometry();
  std::vector<py::ssize_t> s{g.camera().height, g.camera().width, t.channels()};
  if (t.coupling() == Coupling::Coupled) s.push_back(t.channels());
  s.push_back(g.window());
  s.push_back(g.window());
  return s;
}

}  // namespace

void bindModelLtm(py::module_& m) {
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
}

}  // namespace vitrail::python
