"""How the method's loops are compiled: numba, or plain Python for debugging (``FPIRHC_NUMBA=0``).

Every loop of the method is written once, as a function decorated with :func:`jit`, generic over the plant.
A plant supplies its dynamics and their partials as one function of the fixed signature
:data:`PLANT_SIGNATURE`, decorated with :func:`plant_function`::

    f(z (n, D), F (D,), p (P,), r (D,), dz (D, n, D), dF (D, D)) -> None

which writes the response ``r = q^(n)``, ``dz[j, m, k] = dr_j / d z_mk`` and ``dF[j, k] = dr_j / d F_k`` for
the state ``z = [q, q', ..., q^(n-1)]``, the force F and the plant's parameter vector ``p``. Compiled, it is a
numba ``cfunc``: a first-class function whose type depends only on the signature, so each generic kernel is
compiled once for every plant and cached on disk (``cache=True``: once per machine, not per process).

The cfunc's C signature passes the arrays as data pointers with the sizes ``n, D, P``
(:data:`PLANT_SIGNATURE`), not as numba arrays: a cfunc of array arguments rebuilds and reference-counts six
array structures on every call, ~50 ns of a ~100 ns plant call (measured). :func:`plant_function` wraps the plant's
array code in that C signature, and the kernels call it through :func:`call_plant`, which passes the
pointers; the plant's author writes arrays.

With ``FPIRHC_NUMBA=0`` (read at import) the decorators return the Python functions unchanged: the same
code runs interpreted (slow; for stepping through with a debugger), not a second implementation.
"""
from __future__ import annotations

import math
import os
import sys
import types
import warnings

import numpy as np

__all__ = ["ENABLED", "CACHE_DIR", "jit", "jit_inline", "jit_fma", "plant_function", "c_function", "call_plant", "call_plant_at", "LazyFunction",
           "PLANT_SIGNATURE", "Kernel", "ipow", "norm", "symmetrise", "cholesky", "cholesky_n", "cho_solve", "cho_solve_n", "solve_small",
           "matmul_into", "as_c"]

from ._cache import CACHE_DIR, ENABLED, SHARED


def share_across_checkouts() -> bool:
    """Put the kernels of this folder, whatever the checkout's path, in one cache folder of this version of the
    sources (``CACHE_DIR/method``): numba's own locators file a function under a hash of its source's folder
    path, so every worktree or clone compiled its own copy of the same kernels. Safe because the version folder
    is named by a hash of every kernel source (:mod:`fpirhc.method._cache`) and numba checks each function
    against a hash of its file's contents (:data:`fpirhc.method._cache.SHARED`). Uses numba's locator
    classes (``numba.core.caching``); False, and numba's own behaviour, where they are not as expected."""
    try:
        from numba.core import caching

        base, impl = caching.UserProvidedCacheLocator, caching.CacheImpl
        impl._locator_classes.insert  # noqa: B018 - the list numba consults, checked before anything changes
    except (ImportError, AttributeError):
        return False
    here = os.path.dirname(os.path.abspath(__file__))

    class CheckoutFreeLocator(base):
        def __init__(self, py_func, py_file):
            super().__init__(py_func, py_file)
            self._cache_path = os.path.join(CACHE_DIR, "method")

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.dirname(os.path.abspath(py_file)) != here:
                return None  # another package's function: numba's own locators
            return super().from_function(py_func, py_file)

    if not any(c.__name__ == CheckoutFreeLocator.__name__ for c in impl._locator_classes):
        impl._locator_classes.insert(0, CheckoutFreeLocator)
    return True


if ENABLED:
    if "numba" not in sys.modules:  # numba reads its cache folder once, when it is first imported
        os.environ["NUMBA_CACHE_DIR"] = CACHE_DIR
    import numba
    import numba.core.errors
    import numba.extending
    from numba import types as _t

    if SHARED:
        share_across_checkouts()

    # plants are passed to the kernels as first-class functions, which numba labels experimental
    warnings.filterwarnings("ignore", category=numba.NumbaExperimentalFeatureWarning)
    warnings.filterwarnings("ignore", message="First-class function type feature is experimental")
    _ptr = _t.CPointer(_t.float64)
    PLANT_SIGNATURE = _t.void(_ptr, _ptr, _ptr, _ptr, _ptr, _ptr, _t.intp, _t.intp, _t.intp)
    """The C signature of a compiled plant function: the data of z, F, p, r, dz, dF, then n, D and P."""
    # error_model="numpy": a float division by zero gives inf or nan (as numpy and the oracle do), not an exception
    jit = numba.njit(cache=True, nogil=True, error_model="numpy")
    # a function that calls a plant function costs ~85 ns per call even where the call is skipped (numba's
    # first-class function call); inlined into its callers (numba IR, so the same operations), it costs nothing
    jit_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
    # a kernel whose rounding is free to change (the Riccati stage of D > 2): fused multiply-adds allowed, nothing
    # else of fast-math (no reassociation, inf and nan kept)
    jit_fma = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})

    @numba.extending.intrinsic
    def data_pointer(typingctx, arr):
        """The data pointer of a C-contiguous float64 array (what a plant function's C signature takes)."""
        if not (isinstance(arr, _t.Array) and arr.layout == "C" and arr.dtype == _t.float64):
            raise numba.core.errors.TypingError(f"a plant function takes C-contiguous float64 arrays, not {arr}")

        def codegen(context, builder, sig, args):
            return context.make_array(sig.args[0])(context, builder, args[0]).data
        return _ptr(arr), codegen

    @numba.extending.intrinsic
    def row_pointer(typingctx, arr, i):
        """The pointer to ``arr[i, 0, ..]`` of a C-contiguous float64 array: a row's data without the view
        ``arr[i]``, whose reference count numba would update (atomically) on creation and release."""
        if not (isinstance(arr, _t.Array) and arr.layout == "C" and arr.dtype == _t.float64 and arr.ndim >= 2):
            raise numba.core.errors.TypingError(f"row_pointer takes a C-contiguous float64 array of ndim >= 2, not {arr}")
        if not isinstance(i, _t.Integer):
            raise numba.core.errors.TypingError(f"row_pointer takes an integer row, not {i}")

        def codegen(context, builder, sig, args):
            from numba.core import cgutils

            ary = context.make_array(sig.args[0])(context, builder, args[0])
            row = context.cast(builder, args[1], sig.args[1], _t.intp)
            zero = context.get_constant(_t.intp, 0)
            return cgutils.get_item_pointer(context, builder, sig.args[0], ary, [row] + [zero] * (sig.args[0].ndim - 1),
                                            wraparound=False)
        return _ptr(arr, i), codegen

    def c_function(fn, template, signature):
        """A cached cfunc of ``signature`` that calls ``fn`` (inlined) as ``template`` does.

        ``template`` reads the global ``__plant__``; the cfunc is the template's code under ``fn``'s name, file
        and line, with ``__plant__`` bound to ``fn`` compiled. Its cache entry is therefore ``fn``'s, renewed when
        ``fn``'s file changes (a closure would be cached under a key that differs in every process).
        """
        name = fn.__name__ + "__c"
        code = template.__code__.replace(co_name=name, co_qualname=fn.__qualname__ + "__c",
                                         co_filename=fn.__code__.co_filename,
                                         co_firstlineno=fn.__code__.co_firstlineno)
        scope = {"__name__": fn.__module__, "__plant__": jit_inline(fn), "carray": numba.carray}
        return numba.cfunc(signature, cache=True, nopython=True)(types.FunctionType(code, scope, name))

    def _plant_template(z, F, p, r, dz, dF, n, D, P):  # the body of every compiled plant function
        __plant__(carray(z, (n, D)), carray(F, (D,)), carray(p, (P,)), carray(r, (D,)),  # noqa: F821
                  carray(dz, (D, n, D)), carray(dF, (D, D)))  # noqa: F821

    def plant_function(fn):
        """``fn`` as a plant function of :data:`PLANT_SIGNATURE`: a cached numba cfunc, made on first use."""
        return LazyFunction(fn, lambda f: c_function(f, _plant_template, PLANT_SIGNATURE))

    @jit_inline
    def call_plant(f, z, F, p, r, dz, dF):
        """``f(z, F, p, r, dz, dF)`` for a compiled plant function: its arrays as pointers with their sizes."""
        f(data_pointer(z), data_pointer(F), data_pointer(p), data_pointer(r), data_pointer(dz), data_pointer(dF), z.shape[0], z.shape[1], p.size)

    @jit_inline
    def call_plant_at(f, z, F, p, R, DZ, DF, i):
        """``f(z, F, p, R[i], DZ[i], DF[i])``: the results into row i of R (K, D), DZ (K, D, n, D), DF (K, D, D)."""
        f(data_pointer(z), data_pointer(F), data_pointer(p), row_pointer(R, i), row_pointer(DZ, i), row_pointer(DF, i),
          z.shape[0], z.shape[1], p.size)
else:  # pragma: no cover - the debugging mode
    PLANT_SIGNATURE = None

    def jit(fn):
        return fn

    jit_inline = jit
    jit_fma = jit

    def c_function(fn, template, signature):
        return fn

    def plant_function(fn):
        return LazyFunction(fn, lambda f: f)

    def call_plant(f, z, F, p, r, dz, dF):
        f(z, F, p, r, dz, dF)

    def call_plant_at(f, z, F, p, R, DZ, DF, i):
        f(z, F, p, R[i], DZ[i], DF[i])


class LazyFunction:
    """A plant function compiled (or loaded from numba's cache, ~0.1 s each) when first used, not at import:
    ``import fpirhc`` and a sweep whose runs are all cached need none. As a class attribute it reads as the
    compiled function itself (a descriptor, never a bound method); :attr:`compiled` from anywhere else."""

    __slots__ = ("py_func", "_make", "_compiled")

    def __init__(self, fn, make):
        self.py_func, self._make, self._compiled = fn, make, None

    @property
    def compiled(self):
        if self._compiled is None:
            self._compiled = self._make(self.py_func)
        return self._compiled

    def __get__(self, instance, owner=None):
        return self.compiled

    def __repr__(self):
        return f"LazyFunction({self.py_func.__name__!r})"


class Kernel:
    """A compiled function as the method calls it from Python: through its compiled entry point.

    numba's dispatcher types every argument on every call, which for a tuple holding a first-class plant
    function and arrays costs ~70 us, more than a horizon's gradient. The method's call sites always pass
    the same argument types (C-contiguous float64 arrays of a fixed rank, Python ints, floats and bools,
    tuples of those and the plant function, whose type depends only on its signature), so after the first
    call, which compiles or loads the one overload, later calls go straight to it (~5 us). A call site that
    passed other types would be a bug; the shortcut is only taken when the first call left the dispatcher
    with exactly one overload.
    """

    __slots__ = ("fn", "_entry")

    def __init__(self, fn):
        self.fn = fn
        self._entry = None

    def __repr__(self):
        return f"Kernel({getattr(self.fn, '__name__', self.fn)!r})"

    def __call__(self, *args):
        entry = self._entry
        if entry is not None:
            return entry(*args)
        out = self.fn(*args)
        overloads = getattr(self.fn, "overloads", None)
        if overloads is not None and len(overloads) == 1:
            self._entry = next(iter(overloads.values())).entry_point
        return out


@jit
def ipow(u, p):
    """u ** p for u >= 0, by repeated squaring when p is a whole number up to 64 (the paper's exponents are)."""
    if p == math.floor(p) and 0.0 <= p <= 64.0:
        n = int(p)
        out = 1.0
        base = u
        while n > 0:
            if n & 1:
                out *= base
            base *= base
            n >>= 1
        return out
    return u ** p


@jit
def norm(v):
    """Euclidean norm of a 1-d array (inf or nan when an entry is)."""
    s = 0.0
    for i in range(v.size):
        s += v[i] * v[i]
    return math.sqrt(s)


@jit
def symmetrise(M, n):
    """``M[:n, :n] <- (M + M^T) / 2`` in place; returns the largest |diagonal entry| (the pivot scale)."""
    scale = 0.0
    for r in range(n):
        for c in range(r):
            v = 0.5 * (M[r, c] + M[c, r])
            M[r, c] = v
            M[c, r] = v
        scale = max(scale, abs(M[r, r]))
    return scale


@jit_inline
def cholesky_n(A, L, n):
    """Lower Cholesky factor of A (n x n) into L; False if A is not (numerically) positive definite. Inlined, so
    a caller whose n is a compile-time constant (a size token, see ``_riccati_kernels.newton_step``) gets the
    loops unrolled."""
    for j in range(n):
        for kk in range(n):
            L[j, kk] = 0.0
    for j in range(n):
        s = A[j, j]
        for kk in range(j):
            s -= L[j, kk] * L[j, kk]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = A[i, j]
            for kk in range(j):
                t -= L[i, kk] * L[j, kk]
            L[i, j] = t / L[j, j]
    return True


@jit
def cholesky(A, L):
    """:func:`cholesky_n` of the whole of A."""
    return cholesky_n(A, L, A.shape[0])


@jit_inline
def cho_solve_n(L, rhs, out, n):
    """Solve L L^T out = rhs (n unknowns) with the factor of :func:`cholesky_n`; inlined as it is."""
    for i in range(n):
        s = rhs[i]
        for kk in range(i):
            s -= L[i, kk] * out[kk]
        out[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = out[i]
        for kk in range(i + 1, n):
            s -= L[kk, i] * out[kk]
        out[i] = s / L[i, i]


@jit
def cho_solve(L, rhs, out):
    """:func:`cho_solve_n` with all of L."""
    cho_solve_n(L, rhs, out, L.shape[0])


@jit
def solve_small(B, rhs, out):
    """Solve B out = rhs for a small square B (Gaussian elimination, partial pivoting; B and rhs kept).

    A diagonal B (every plant of the paper: dr/dF = diag(1/m)) is solved exactly as rhs / diag.
    """
    n = B.shape[0]
    diagonal = True
    for i in range(n):
        for j in range(n):
            if i != j and B[i, j] != 0.0:
                diagonal = False
    if diagonal:
        for i in range(n):
            out[i] = rhs[i] / B[i, i]
        return
    A = B.copy()
    b = rhs.copy()
    for c in range(n):
        piv = c
        for i in range(c + 1, n):
            if abs(A[i, c]) > abs(A[piv, c]):
                piv = i
        if piv != c:
            for j in range(n):
                A[c, j], A[piv, j] = A[piv, j], A[c, j]
            b[c], b[piv] = b[piv], b[c]
        for i in range(c + 1, n):
            f = A[i, c] / A[c, c]
            for j in range(c, n):
                A[i, j] -= f * A[c, j]
            b[i] -= f * b[c]
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= A[i, j] * out[j]
        out[i] = s / A[i, i]


@jit
def matmul_into(A, B, out):
    """``out = A B`` for small matrices, each entry summed from 0 in order. numpy's matmul may use fused
    multiply-adds (BLAS) and so differs from a loop in the last bit; every such product of the method is this."""
    for r in range(out.shape[0]):
        for c in range(out.shape[1]):
            acc = 0.0
            for t in range(A.shape[1]):
                acc += A[r, t] * B[t, c]
            out[r, c] = acc


def as_c(a) -> np.ndarray:
    """A C-contiguous float64 copy-if-needed of ``a`` (what the kernels' signatures take)."""
    return np.ascontiguousarray(a, dtype=np.float64)
