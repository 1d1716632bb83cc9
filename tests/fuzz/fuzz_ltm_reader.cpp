// SPDX-License-Identifier: Apache-2.0
// Fuzz target for the LTM / dictionary file readers (libvitrail/src/io).
//
// Every reader must, on any input, either succeed or throw vitrail::FormatError (OutOfRange for
// a region outside a valid file's camera); anything else — another exception, a crash, a
// sanitizer report, a hang, an allocation beyond the fuzzer's RSS limit — is a bug.
//
// Two builds (tests/fuzz/build.sh):
//  - with clang and -fsanitize=fuzzer: a libFuzzer binary
//      build-fuzz/fuzz_ltm_reader -max_len=65536 -rss_limit_mb=2048 build-fuzz/seeds
//  - otherwise (g++ with ASan/UBSan): a standalone driver that runs files, or mutates seeds
//      build-fuzz/fuzz_ltm_reader --make-seeds build-fuzz/seeds
//      build-fuzz/fuzz_ltm_reader --mutate 20000 build-fuzz/seeds/*.exr
//      build-fuzz/fuzz_ltm_reader --seconds 60 build-fuzz/seeds/*.exr   (what scripts/run_tests.sh runs)
#include <sys/mman.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "vitrail/io/dictionary_file.h"
#include "vitrail/io/ltm_file.h"

namespace {

/// One in-memory file, rewritten for every input: no disk traffic, and the readers see a path.
const std::string& inputPath() {
  static const std::string path = [] {
    const int fd = ::memfd_create("vitrail-fuzz", 0);
    if (fd < 0) std::abort();
    return "/proc/self/fd/" + std::to_string(fd);
  }();
  return path;
}

void writeInput(const std::uint8_t* data, std::size_t size) {
  const int fd = std::stoi(inputPath().substr(inputPath().rfind('/') + 1));
  if (::ftruncate(fd, 0) != 0) std::abort();
  std::size_t done = 0;
  while (done < size) {
    const ssize_t n = ::pwrite(fd, data + done, size - done, off_t(done));
    if (n <= 0) std::abort();
    done += std::size_t(n);
  }
}

template <class F>
void expectOnlyFormatErrors(const char* reader, F&& f) {
  try {
    f();
  } catch (const vitrail::FormatError&) {
  } catch (const vitrail::OutOfRange&) {
  } catch (const std::exception& e) {
    std::fprintf(stderr, "fuzz_ltm_reader: %s threw something other than FormatError: %s\n", reader, e.what());
    std::abort();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  writeInput(data, size);
  const std::string& path = inputPath();
  expectOnlyFormatErrors("inspectLtm", [&] { vitrail::inspectLtm(path); });
  expectOnlyFormatErrors("loadLtm", [&] { vitrail::loadLtm(path); });
  expectOnlyFormatErrors("loadLtmRegion", [&] { vitrail::loadLtmRegion(path, 1, 1, 2, 2); });
  expectOnlyFormatErrors("loadDictionaryExr", [&] { vitrail::loadDictionaryExr(path); });
  return 0;
}

#ifndef VITRAIL_LIBFUZZER
namespace {

std::string readFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void run(const std::string& bytes) {
  LLVMFuzzerTestOneInput(reinterpret_cast<const std::uint8_t*>(bytes.data()), bytes.size());
}

/// Small valid files of every kind, to seed mutation.
void makeSeeds(const std::string& dir) {
  using namespace vitrail;
  std::mt19937 rng(1);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  const BandGeometry g({6, 5}, {3, 4}, 3);
  Ltm b = Ltm::zeros(g, 3);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 6; ++x)
      for (int c = 0; c < 3; ++c)
        for (int i = 0; i < 9; ++i) b.weights(x, y, c)[i] = u(rng);
  clearStructuralZeros(b);
  b.metadata()["method"] = std::string("eq7");
  LtmFileOptions o;
  o.mosaicTile = 6;
  o.codeTile = 2;
  saveLtm(b, dir + "/banded.exr", o);
  auto atoms = std::make_shared<AtomSet>();
  atoms->count = 4;
  atoms->window = 3;
  atoms->atoms.assign(4 * 9, 1.f / 9);
  std::vector<std::uint64_t> rs{0};
  std::vector<CodeTerm> terms;
  for (int r = 0; r < 6 * 5 * 3; ++r) {
    for (int e = 0; e < r % 3; ++e) terms.push_back({std::uint16_t(e), std::int8_t(e - 1), 0, u(rng)});
    rs.push_back(terms.size());
  }
  const Ltm c = Ltm::fromCodes(g.withWindow(5), 3, atoms, rs, terms);
  saveLtm(c, dir + "/coded.exr", o);
  saveDictionaryExr(Dictionary::fromAtoms(3, std::vector<float>(5 * 9, 0.5f)), dir + "/dictionary.exr");
  // Calibrated maps: a homography (an m33d with a general third column) on a crop (offset
  // attributes), and a dense map in its own part with NaN (blind) pixels.
  const BandGeometry gh({12, 10}, {3, 4}, 3, Homography2{{0.25, 0.01, 0.1, 0.0, 0.4, 0.2, 0.002, 0.001, 1.0}});
  Ltm hb = Ltm::zeros(gh.cropped(2, 3, {6, 5}, 0, 0, {3, 4}), 1);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 6; ++x)
      for (int i = 0; i < 9; ++i) hb.weights(x, y, 0)[i] = u(rng);
  clearStructuralZeros(hb);
  saveLtm(hb, dir + "/homography.exr", o);
  auto dense = std::make_shared<DenseMap>();
  dense->size = {6, 5};
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 6; ++x) {
      const bool blind = (x + y) % 7 == 0;
      dense->uv.push_back(blind ? std::nanf("") : 0.5f * x + 0.1f);
      dense->uv.push_back(blind ? std::nanf("") : 0.7f * y + 0.2f);
    }
  const BandGeometry gd({6, 5}, {3, 4}, 3, std::shared_ptr<const DenseMap>(dense));
  Ltm db = Ltm::zeros(gd, 1);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 6; ++x)
      for (int i = 0; i < 9; ++i) db.weights(x, y, 0)[i] = u(rng);
  clearStructuralZeros(db);
  saveLtm(db, dir + "/dense.exr", o);
  const Ltm dc = Ltm::fromCodes(gd.withWindow(5), 1, atoms, std::vector<std::uint64_t>(31, 0), {});
  saveLtm(dc, dir + "/dense_coded.exr", o);
  std::printf("seeds written to %s\n", dir.c_str());
}

void mutate(std::string& d, std::mt19937& rng) {
  std::uniform_int_distribution<int> kind(0, 5), byte(0, 255);
  auto pos = [&](std::size_t n) { return std::uniform_int_distribution<std::size_t>(0, n ? n - 1 : 0)(rng); };
  const int edits = 1 + int(rng() % 8);
  for (int e = 0; e < edits && !d.empty(); ++e) {
    switch (kind(rng)) {
      case 0: d[pos(d.size())] = char(byte(rng)); break;                       // random byte
      case 1: d[pos(d.size())] ^= char(1 << (rng() % 8)); break;               // bit flip
      case 2: d.resize(pos(d.size() + 1)); break;                              // truncate
      case 3: d.insert(pos(d.size()), std::string(1 + rng() % 16, char(byte(rng)))); break;
      case 4: {                                                                // boundary int
        const std::size_t at = pos(d.size() > 4 ? d.size() - 4 : 1);
        const std::uint32_t v[] = {0, 1, 0x7fffffff, 0x80000000, 0xffffffff, 65536, 4097};
        const std::uint32_t x = v[rng() % 7];
        for (int i = 0; i < 4 && at + i < d.size(); ++i) d[at + i] = char((x >> (8 * i)) & 0xff);
        break;
      }
      default: {                                                               // duplicate a range
        const std::size_t a = pos(d.size()), n = std::min<std::size_t>(d.size() - a, 1 + rng() % 64);
        d.insert(pos(d.size()), d.substr(a, n));
      }
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> files;
  long mutations = 0;
  double seconds = 0;  // > 0: mutate until this much time has passed (and at least `mutations`)
  unsigned seed = 1;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--make-seeds" && i + 1 < argc) {
      makeSeeds(argv[++i]);
      return 0;
    } else if (a == "--mutate" && i + 1 < argc) {
      mutations = std::atol(argv[++i]);
    } else if (a == "--seconds" && i + 1 < argc) {
      seconds = std::atof(argv[++i]);
    } else if (a == "--seed" && i + 1 < argc) {
      seed = unsigned(std::atol(argv[++i]));
    } else {
      files.push_back(a);
    }
  }
  if (files.empty()) {
    std::fprintf(stderr, "usage: %s [--make-seeds DIR] [--mutate N] [--seconds T] [--seed S] FILE...\n", argv[0]);
    return 2;
  }
  std::vector<std::string> inputs;
  for (const auto& f : files) inputs.push_back(readFile(f));
  for (const auto& in : inputs) run(in);
  std::mt19937 rng(seed);
  const auto start = std::chrono::steady_clock::now();
  const auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count(); };
  long k = 0;
  for (; k < mutations || (seconds > 0 && elapsed() < seconds); ++k) {
    std::string d = inputs[std::size_t(rng() % inputs.size())];
    mutate(d, rng);
    run(d);
    if ((k + 1) % 5000 == 0) std::printf("%ld mutations\n", k + 1);
  }
  std::printf("%zu files, %ld mutations in %.0f s: no crash, only FormatError\n", inputs.size(), k, elapsed());
  return 0;
}
#endif
