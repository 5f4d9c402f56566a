/* The bus hot path's byte-level work, compiled: the same four functions as the pure-Python ones in
 * umi_core/checks.py (which stay as the reference and the fallback where no C compiler is at hand;
 * tests/test_checks.py holds the two to the same answers).
 *
 * Why C: on a shared 2-core VM every Python operation of the typed layer runs 2-3x slower than in a hot
 * loop, right after each wake-up; these three steps are ~25 us of a ~150 us round trip in Python and a few us
 * here (docs/bus.md, "A compiled hot path").
 *
 * Nothing here trusts the payload: every read is bounds-checked, anything unexpected answers "don't know"
 * (None / 0 / "may be non-finite"), which sends the caller down the exact pure-Python path.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

/* A leading Header is field 1, wire type 2 (tag 0x0A) with a one-byte length. Returns the offset just past
 * it, 0 if there is none (the same rule as checks.after_header). */
static Py_ssize_t header_end(const unsigned char *p, Py_ssize_t n) {
    if (n > 1 && p[0] == 0x0A && p[1] < 0x80) return 2 + p[1];
    return 0;
}

static PyObject *after_header(PyObject *self, PyObject *arg) {
    Py_buffer b;
    if (PyObject_GetBuffer(arg, &b, PyBUF_SIMPLE) < 0) return NULL;
    Py_ssize_t end = header_end(b.buf, b.len);
    PyBuffer_Release(&b);
    return PyLong_FromSsize_t(end);
}

/* See checks.payload_may_be_non_finite: a non-finite IEEE-754 value has all exponent bits set, so its
 * little-endian wire bytes end in 0x7F or 0xFF preceded by a byte >= 0xF0 (double) or >= 0x80 (float). */
static int scan(const unsigned char *p, Py_ssize_t n, Py_ssize_t start, int doubles_only) {
    const unsigned char first_min = doubles_only ? 0xF0 : 0x80;
    for (Py_ssize_t i = (start < 0 ? 0 : start) + 1; i < n; i++) {
        if ((p[i] & 0x7F) == 0x7F && p[i - 1] >= first_min) return 1;
    }
    return 0;
}

static PyObject *payload_may_be_non_finite(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"payload", "start", "doubles_only", NULL};
    Py_buffer b;
    Py_ssize_t start = 0;
    int doubles_only = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "y*|np", names, &b, &start, &doubles_only)) return NULL;
    const int found = scan(b.buf, b.len, start, doubles_only);
    PyBuffer_Release(&b);
    return PyBool_FromLong(found);
}

static PyObject *body_may_be_non_finite(PyObject *self, PyObject *args, PyObject *kwargs) {
    static char *names[] = {"payload", "doubles_only", NULL};
    Py_buffer b;
    int doubles_only = 0;
    if (!PyArg_ParseTupleAndKeywords(args, kwargs, "y*|p", names, &b, &doubles_only)) return NULL;
    const int found = scan(b.buf, b.len, header_end(b.buf, b.len), doubles_only);
    PyBuffer_Release(&b);
    return PyBool_FromLong(found);
}

/* A base-128 varint at p[*i..end); 0 if it runs past end or over 10 bytes (bits past 64 are dropped, as
 * protobuf's decoder drops them). */
static int read_varint(const unsigned char *p, Py_ssize_t end, Py_ssize_t *i, unsigned long long *out) {
    unsigned long long value = 0;
    for (int shift = 0; shift < 70 && *i < end; shift += 7) {
        unsigned char byte = p[(*i)++];
        value |= (unsigned long long)(byte & 0x7F) << shift;
        if (!(byte & 0x80)) {
            *out = value;
            return 1;
        }
    }
    return 0;
}

/* read_header(payload) -> (sent_ns, seq, source, host) from the leading Header, or None where there is no
 * leading Header or it holds something unexpected (then the caller reads the decoded message's header). */
static PyObject *read_header(PyObject *self, PyObject *arg) {
    Py_buffer b;
    if (PyObject_GetBuffer(arg, &b, PyBUF_SIMPLE) < 0) return NULL;
    const unsigned char *p = b.buf;
    const Py_ssize_t end = header_end(p, b.len);
    unsigned long long sent_ns = 0, seq = 0;
    PyObject *source = NULL, *host = NULL, *result = NULL;
    if (end == 0 || end > b.len) goto done;
    for (Py_ssize_t i = 2; i < end;) {
        unsigned long long tag, value;
        if (!read_varint(p, end, &i, &tag)) goto done;
        const unsigned long long field = tag >> 3, wire_type = tag & 7;
        if (field == 0 || field > 536870911) goto done;  /* not a field number: the decoder refuses it */
        if (wire_type == 0) {
            if (!read_varint(p, end, &i, &value)) goto done;
            if (field == 2) sent_ns = value;
            else if (field == 3) seq = value;
        } else if (wire_type == 2) {
            if (!read_varint(p, end, &i, &value) || value > (unsigned long long)(end - i)) goto done;
            if (field == 4 || field == 5) {
                /* Every occurrence is decoded (the last one counts), as the decoder checks each one's UTF-8. */
                PyObject *text = PyUnicode_DecodeUTF8((const char *)p + i, (Py_ssize_t)value, NULL);
                if (text == NULL) goto done;
                PyObject **slot = field == 4 ? &source : &host;
                Py_XDECREF(*slot);
                *slot = text;
            }
            i += (Py_ssize_t)value;
        } else {
            goto done;  /* no fixed-width fields in a Header: not one we know */
        }
    }
    if ((source == NULL && (source = PyUnicode_FromStringAndSize("", 0)) == NULL) ||
        (host == NULL && (host = PyUnicode_FromStringAndSize("", 0)) == NULL)) goto done;
    /* sent_ns is an int64 on the wire: two's complement in the varint's 64 bits. */
    result = Py_BuildValue("(LKOO)", (long long)sent_ns, seq, source, host);
done:
    Py_XDECREF(source);
    Py_XDECREF(host);
    PyBuffer_Release(&b);
    if (result == NULL) {
        PyErr_Clear();  /* invalid UTF-8 (or no memory): "don't know", the decoded message says */
        Py_RETURN_NONE;
    }
    return result;
}

static PyMethodDef methods[] = {
    {"after_header", after_header, METH_O, "Offset just past a leading Header field (length < 128), or 0."},
    {"payload_may_be_non_finite", (PyCFunction)(void (*)(void))payload_may_be_non_finite,
     METH_VARARGS | METH_KEYWORDS, "Whether the payload, from start on, may hold a non-finite float."},
    {"body_may_be_non_finite", (PyCFunction)(void (*)(void))body_may_be_non_finite,
     METH_VARARGS | METH_KEYWORDS, "payload_may_be_non_finite past a leading Header."},
    {"read_header", read_header, METH_O, "(sent_ns, seq, source, host) of the leading Header, or None."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "umi_core._wire", NULL, -1, methods};

PyMODINIT_FUNC PyInit__wire(void) { return PyModule_Create(&module); }
