// What the compiled modules of control_core share: float64 buffers from Python, refused with a
// TypeError naming the argument when their type or shape is wrong, and row-major Eigen maps of them.
#pragma once

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <Eigen/Core>
#include <cstdio>
#include <string>
#include <string_view>

namespace control_core {

using RowMap = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;
using RowMapMut = Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;

// A double for an error message: PyErr_Format has no float conversions (pass it with %s).
inline std::string number(double x) {
  char text[32];
  std::snprintf(text, sizeof text, "%.17g", x);
  return text;
}

// A float64 C-contiguous buffer of the expected shape (rows, cols), or a TypeError naming `what`.
class Buffer {
 public:
  Buffer() { view_.obj = nullptr; }
  ~Buffer() {
    if (view_.obj != nullptr) PyBuffer_Release(&view_);
  }
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;

  bool get(PyObject* obj, const char* what, Py_ssize_t rows, Py_ssize_t cols, bool writable) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &view_, flags) != 0) {
      PyErr_Format(PyExc_TypeError, "%s: a C-contiguous%s float64 array is required", what,
                   writable ? " writable" : "");
      return false;
    }
    bool is_double = view_.itemsize == 8 && view_.format != nullptr &&
                     (std::string_view(view_.format) == "d" || std::string_view(view_.format) == "<d" ||
                      std::string_view(view_.format) == "=d");
    Py_ssize_t r = view_.ndim >= 1 ? view_.shape[0] : 1;
    Py_ssize_t c = view_.ndim == 2 ? view_.shape[1] : 1;
    bool shape_ok = (view_.ndim == 2 || (view_.ndim == 1 && cols == 1)) && (rows < 0 || r == rows) && c == cols;
    if (!is_double || !shape_ok) {
      PyErr_Format(PyExc_TypeError, "%s: a float64 array of shape (%zd, %zd) is required, got format %s ndim %d", what,
                   rows < 0 ? r : rows, cols, view_.format ? view_.format : "?", view_.ndim);
      return false;
    }
    rows_ = r;
    return true;
  }
  double* data() const { return static_cast<double*>(view_.buf); }
  Py_ssize_t rows() const { return rows_; }

 private:
  Py_buffer view_;
  Py_ssize_t rows_ = 0;
};

}  // namespace control_core
