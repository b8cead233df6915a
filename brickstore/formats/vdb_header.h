// The OpenVDB file header and grid directory, read without OpenVDB
// (vdb_importer.cpp): what the importer checks before it lets OpenVDB parse a
// file. Private; exposed for the header fuzz target.
#pragma once

#include <string>
#include <vector>

namespace volstream::brickstore::detail {

struct VdbGridDescriptor {
  std::string name;  ///< the name File::readGrid() resolves ("name" or "name[N]")
  std::string type;  ///< e.g. "Tree_float_5_4_3", without the _HalfFloat suffix
};

/// Walks the header, file metadata and grid descriptors of `path` and checks
/// that every grid lies inside the file. Throws Error: kIo (cannot open),
/// kBadHeader (not a supported VDB), kTruncated (ends early).
std::vector<VdbGridDescriptor> readVdbGridDirectory(const std::string& path);

}  // namespace volstream::brickstore::detail
