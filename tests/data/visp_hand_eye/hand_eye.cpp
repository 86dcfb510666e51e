// Reference hand-eye solutions of ViSP's vpHandEyeCalibration::calibrate, written as JSON.
//
// Reads motions.txt (written by write_motions.py): for each set a line "MODE N", then N lines
// of the row-major cMo and bMe (4x4 each) of a view. Eye-in-hand: calibrate(cMo, bMe) gives
// eMc. Eye-to-hand (camera fixed, target on the flange): the same call with eMb = bMe^-1 in
// place of bMe gives bMc. Writes, per set, the mode, the status and the 4x4 result to the
// JSON file named second (calibrate() prints its own residuals on stdout).
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/vision/vpHandEyeCalibration.h>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

static vpHomogeneousMatrix read_matrix(std::istream& in) {
  vpHomogeneousMatrix M;
  for (unsigned i = 0; i < 4; ++i)
    for (unsigned j = 0; j < 4; ++j) in >> M[i][j];
  return M;
}

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s motions.txt out.json\n", argv[0]);
    return 2;
  }
  std::ifstream in(argv[1]);
  std::FILE* out = std::fopen(argv[2], "w");
  if (!in || !out) {
    std::fprintf(stderr, "cannot open %s or %s\n", argv[1], argv[2]);
    return 2;
  }
  std::string mode;
  unsigned n = 0;
  bool first = true;
  std::fprintf(out, "{\n  \"cases\": [\n");
  while (in >> mode >> n) {
    std::vector<vpHomogeneousMatrix> cMo, rMe;
    for (unsigned k = 0; k < n; ++k) {
      cMo.push_back(read_matrix(in));
      vpHomogeneousMatrix bMe = read_matrix(in);
      rMe.push_back(mode == "eye_to_hand" ? bMe.inverse() : bMe);
    }
    vpHomogeneousMatrix X;
    int status = vpHandEyeCalibration::calibrate(cMo, rMe, X);
    std::fprintf(out, "%s    {\"mode\": \"%s\", \"views\": %u, \"status\": %d, \"X\": [", first ? "" : ",\n",
                 mode.c_str(), n, status);
    for (unsigned i = 0; i < 4; ++i) {
      std::fprintf(out, "%s[", i ? ", " : "");
      for (unsigned j = 0; j < 4; ++j) std::fprintf(out, "%s%.17g", j ? ", " : "", X[i][j]);
      std::fprintf(out, "]");
    }
    std::fprintf(out, "]}");
    first = false;
  }
  std::fprintf(out, "\n  ]\n}\n");
  std::fclose(out);
  return 0;
}
