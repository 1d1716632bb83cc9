// SPDX-License-Identifier: Apache-2.0
#include "vitrail/relight/relight.h"

#include <vector>

#include "light_planes.h"
#include "vitrail/model/parallel.h"

namespace vitrail {

namespace {

using detail::PaddedLight;

inline float windowDot(const float* weights, const float* plane, int stride, int w) {
  float acc = 0.f;
  for (int i = 0; i < w; ++i) {
    const float* lrow = plane + std::size_t(i) * stride;
    const float* wrow = weights + i * w;
    for (int j = 0; j < w; ++j) acc += wrow[j] * lrow[j];
  }
  return acc;
}

// Coded rows (eqs. 8, 11): y = sum_t weight_t * (shifted atom_t . light window), straight from
// the codes; s terms cost s w_d^2 multiply-adds, and no band is ever decoded.
void relightCoded(const Ltm& ltm, const PaddedLight& planes, ImageView out, int threads) {
  const BandGeometry& g = ltm.geometry();
  const AtomSet& atoms = ltm.atoms();
  const int wd = atoms.window, o = ltm.atomOffset(), h = g.halfWindow(), C = ltm.channels(), S = ltm.slots();
  const int Wl = g.light().width, Hl = g.light().height;
  parallelFor(0, g.camera().height, threads, [&](std::int64_t yy, int) {
    const int y = int(yy);
    for (int x = 0; x < g.camera().width; ++x) {
      const Anchor a = g.anchor(x, y);
      const bool inside = a.x >= 0 && a.y >= 0 && a.x < Wl && a.y < Hl;
      float* dst = out.pixel(y, x);
      for (int c = 0; c < C; ++c) {
        float acc = 0.f;
        for (int s = 0; s < S; ++s) {
          const float* plane = planes.plane(planes.channels == 1 ? 0 : (S == 1 ? c : s));
          const std::size_t r = ltm.rowIndex(x, y, c, s);
          for (const CodeTerm* e = ltm.termsBegin(r); e != ltm.termsEnd(r); ++e) {
            const float* atom = atoms.atom(e->atom);
            // Top-left window cell of the shifted atom, in padded light coordinates.
            const int u0 = a.x + o + e->dx, v0 = a.y + o + e->dy;
            if (inside) {
              acc += e->weight * windowDot(atom, plane + std::size_t(v0) * planes.stride + u0, planes.stride, wd);
            } else {
              float dot = 0.f;
              for (int i = 0; i < wd; ++i)
                for (int j = 0; j < wd; ++j) {
                  const int u = u0 + j - h, v = v0 + i - h;  // unpadded light coordinates
                  if (u < 0 || v < 0 || u >= Wl || v >= Hl) continue;
                  dot += atom[i * wd + j] * plane[std::size_t(v + h) * planes.stride + u + h];
                }
              acc += e->weight * dot;
            }
          }
        }
        dst[c] = acc;
      }
    }
  });
}

}  // namespace

void relight(const Ltm& ltm, ConstImageView light, ImageView out, int threads) {
  detail::checkLight(ltm.geometry(), ltm.channels(), light, "relight");
  const BandGeometry& g = ltm.geometry();
  require(out.width == g.camera().width && out.height == g.camera().height && out.channels == ltm.channels(),
          "relight: output is ", out.width, "x", out.height, "x", out.channels, ", expected ", g.camera().width,
          "x", g.camera().height, "x", ltm.channels());
  const int w = g.window(), h = g.halfWindow(), C = ltm.channels(), S = ltm.slots();
  // Some windows reach further than h outside the plane only with wild affine maps; clamp
  // the anchor into the padded range and treat such windows cell by cell.
  PaddedLight planes;
  detail::padLight(light, h, planes);
  if (ltm.kind() == LtmKind::Coded) return relightCoded(ltm, planes, out, threads);
  const int nu = g.nu();
  parallelFor(0, g.camera().height, threads, [&](std::int64_t yy, int) {
    const int y = int(yy);
    for (int x = 0; x < g.camera().width; ++x) {
      const Anchor a = g.anchor(x, y);
      const bool inside = a.x >= 0 && a.y >= 0 && a.x < g.light().width && a.y < g.light().height;
      float* dst = out.pixel(y, x);
      for (int c = 0; c < C; ++c) {
        const float* wts = ltm.weights(x, y, c);
        float acc = 0.f;
        for (int s = 0; s < S; ++s) {
          const int lc = planes.channels == 1 ? 0 : (S == 1 ? c : s);
          const float* plane = planes.plane(lc);
          if (inside) {
            // Window top-left in padded coordinates: (a.x - h + h, a.y - h + h).
            acc += windowDot(wts + s * nu, plane + std::size_t(a.y) * planes.stride + a.x, planes.stride, w);
          } else {
            for (int i = 0; i < w; ++i)
              for (int j = 0; j < w; ++j) {
                const std::int64_t m = g.lightIndex(a, i, j);
                if (m < 0) continue;
                const int u = int(m % g.light().width), v = int(m / g.light().width);
                acc += wts[s * nu + i * w + j] * plane[std::size_t(v + h) * planes.stride + u + h];
              }
          }
        }
        dst[c] = acc;
      }
    }
  });
}

Image relight(const Ltm& ltm, ConstImageView light, int threads) {
  Image out(ltm.geometry().camera().height, ltm.geometry().camera().width, ltm.channels());
  relight(ltm, light, out.view(), threads);
  return out;
}

ImageStack relightStack(const Ltm& ltm, ConstStackView lights, int threads) {
  const BandGeometry& g = ltm.geometry();
  ImageStack out(lights.count, g.camera().height, g.camera().width, ltm.channels());
  for (int p = 0; p < lights.count; ++p) {
    ImageView dst{out.data() + std::size_t(p) * out.view().frameStride(), g.camera().height, g.camera().width,
                  ltm.channels()};
    relight(ltm, lights.frame(p), dst, threads);
  }
  return out;
}

}  // namespace vitrail
