// SPDX-License-Identifier: Apache-2.0
/// \file
/// \brief Dictionary files in the LTM container: one OpenEXR part `"dictionary"`.
///
/// The part is a tiled FLOAT mosaic (channel `"Y"`) of the K unit-mass `w × w` atoms on a
/// near-square grid of `cols = ceil(sqrt(K))` columns (atom k at grid cell (k mod cols,
/// k div cols), unused cells 0), with `vitrail:kind = "dictionary"`, `vitrail:atomCount`,
/// `vitrail:atomWindow`, `vitrail:atomColumns`, the metadata as `vitrail:meta:<key>` and the
/// learner's history as the CSV text attribute `vitrail:history` (one line per record, the
/// fields of `LearningRecord` in declaration order, reals with 17 significant digits so they
/// round-trip exactly). The rules of `ltm_file.h` (atomic writes, validation, errors) apply.
#pragma once

#include <string>

#include "vitrail/io/ltm_file.h"
#include "vitrail/learning/dictionary.h"

namespace vitrail {

/// Writes `dict` to `path` atomically. \throw InvalidArgument if it is empty; IoError.
void saveDictionaryExr(const Dictionary& dict, const std::string& path, const LtmFileOptions& options = {});

/// Reads a dictionary file (or the dictionary part of a coded LTM file).
/// \throw IoError, FormatError (not a dictionary, invalid atoms, inconsistent attributes).
Dictionary loadDictionaryExr(const std::string& path);

}  // namespace vitrail
