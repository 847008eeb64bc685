"""Lane-parallel C for CasADi SX Functions: one instruction stream evaluated for several particles at once.

CasADi's code generator writes scalar C, so a swarm is a loop of scalar rollouts, and a GMS substep,
bound by one ``log`` and two ``exp``, runs at the speed of scalar libm (~70 ns per particle per
substep here). This module lowers the *same* SX instruction list (``Function.instruction_id``,
``instruction_input``, ...) to C on GCC vector types (``vector_size``), one lane per particle, and
wraps the result in CasADi's external-function API: it loads with ``casadi.external`` and maps
(over threads, over particle groups) like any other Function. The model stays the symbolic CasADi
model; only the evaluation is vectorised.

Semantics are CasADi's, lane by lane: comparisons and logic give 1.0/0.0 when used as numbers (kept
as bit masks while they feed logic and ``if_else``), ``if_else`` is a blend, ``fmax``/``fmin``
return the non-NaN operand, ``sign`` is ``casadi_sign``; built with ``-ffp-contract=off``, so no
operation is fused. ``exp``/``log`` come from one of three sources (``math_kind``):

* ``"mvec"``: glibc's vector libmvec (``_ZGVdN4v_exp``, ``_ZGVdN4v_log``; within 4 ulp). A lane
  outside its fast range (``|x| > 708`` for exp, non-normal for log) would send the whole vector
  to a scalar fallback six times slower, so such lanes are computed alone;
* ``"poly"``: branch-free vector versions of fdlibm's ``e_exp.c``/``e_log.c`` written here (within
  1 ulp of glibc; for C libraries without libmvec);
* ``"libm"``: glibc's scalar functions lane by lane: the kernel then gives CasADi's results bit for
  bit (the tests' reference).

:func:`lane_rollout_cost` builds the kernel a swarm needs: per lane ``p = prepare(theta, shared)``,
then ``n`` steps ``(x, acc) <- step(x, p, u_k, y_k, acc)`` from ``x = 0, acc = 0``, and ``acc / n``;
the statements of two or three register groups are interleaved so that the CPU overlaps their
dependency chains. A kernel is built for a record capacity (:func:`record_capacity`, a power of two)
and runs over the record's own length, so records of similar length share one library. :func:`lane_function` evaluates any SX Function one register of lanes at a time.
Both return ``(None, None)`` (callers keep CasADi's scalar path) where this is not an x86-64 CPU,
there is no C compiler, the build fails, an operation has no lane form, or ``WORKBENCH_NO_COMPILE``
or ``WORKBENCH_NO_LANES`` is set. Libraries are cached beside :func:`workbench.compile.compiled`'s.
"""

from __future__ import annotations

import hashlib
import math
import os
import platform
import subprocess
import tempfile
import warnings
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from pathlib import Path

import casadi as ca

from workbench.compile import cache_dir, compiler

_NAMES = {getattr(ca, name): name for name in dir(ca) if name.startswith("OP_")}

_BINARY = {"OP_ADD": "({a} + {b})", "OP_SUB": "({a} - {b})", "OP_MUL": "({a} * {b})", "OP_DIV": "({a} / {b})",
           "OP_FMAX": "sel(({a} > {b}) | ({b} != {b}), {a}, {b})",
           "OP_FMIN": "sel(({a} < {b}) | ({b} != {b}), {a}, {b})",
           "OP_POW": "lanes2(pow, {a}, {b})", "OP_CONSTPOW": "lanes2(pow, {a}, {b})",
           "OP_ATAN2": "lanes2(atan2, {a}, {b})", "OP_FMOD": "lanes2(fmod, {a}, {b})"}
_UNARY = {"OP_ASSIGN": "{a}", "OP_NEG": "(-{a})", "OP_SQ": "({a} * {a})", "OP_TWICE": "({a} + {a})",
          "OP_INV": "(ONE / {a})", "OP_FABS": "((vd)((vl){a} & ABS_BITS))",
          "OP_SIGN": "sel({a} < ZERO, -ONE, sel({a} > ZERO, ONE, {a}))", "OP_EXP": "v_exp({a})",
          "OP_LOG": "v_log({a})", "OP_SQRT": "lanes1(sqrt, {a})", "OP_SIN": "lanes1(sin, {a})",
          "OP_COS": "lanes1(cos, {a})", "OP_TAN": "lanes1(tan, {a})", "OP_TANH": "lanes1(tanh, {a})",
          "OP_FLOOR": "lanes1(floor, {a})", "OP_CEIL": "lanes1(ceil, {a})", "OP_ERF": "lanes1(erf, {a})",
          "OP_EXPM1": "lanes1(expm1, {a})", "OP_LOG1P": "lanes1(log1p, {a})"}

_HARDWARE = {"avx2": (4, "d", ("-mavx2",)), "sse2": (2, "b", ())}
"""Vector ISA -> (doubles per register, libmvec ABI letter, gcc flags)."""

FLAGS = ("-O3", "-fno-semantic-interposition", "-ffp-contract=off", "-mtune=native")


def _literal(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "INFINITY" if value > 0 else "-INFINITY"
    return float(value).hex()


_MASK_OPS = {"OP_LT": "<", "OP_LE": "<=", "OP_EQ": "==", "OP_NE": "!="}


def sx_statements(fun: ca.Function, inputs: list[list[str]], outputs: list[list[str]],
                  work: str = "w") -> list[str]:
    """C statements evaluating the SX Function ``fun`` on ``vd`` values, one per instruction.

    Comparisons and logic keep their results as lane masks (``vl``, all bits set for true) while
    they feed only logic and ``if_else_zero``; a mask used as a number becomes 1.0/0.0 (``b2d``), so
    the values are CasADi's.

    Parameters
    ----------
    fun : casadi.Function
        An SX Function (``fun.is_a("SXFunction")``).
    inputs, outputs : list of list of str
        Per input (output), one C expression (lvalue) per nonzero.
    work : str
        Prefix of the work variables (declared by :func:`work_names`).

    Returns
    -------
    list of str
    """
    if not fun.is_a("SXFunction"):
        raise TypeError(f"{fun.name()}: lane-parallel C needs an SX Function, got {fun.class_name()}")
    size = max(fun.sz_w(), 1)
    is_mask = [False] * size
    version = [0] * size  # work variables are reused: (index, version) names one value
    negation = {}  # mask value -> the mask value it negates (OP_NOT)
    selected = {}  # value -> (mask value, operand value) of an OP_IF_ELSE_ZERO

    def value(i):
        return f"b2d({work}m{i})" if is_mask[i] else f"{work}{i}"

    def mask(i):
        return f"{work}m{i}" if is_mask[i] else f"truth({work}{i})"

    def current(i):
        return i, version[i]

    def fused_if_else(a, b):
        """``if_else(c, x, y)`` arrives as ``(c ? x : 0) + (!c ? y : 0)``: one blend of the kept operands."""
        pick_a, pick_b = selected.get(current(a)), selected.get(current(b))
        if pick_a is None or pick_b is None:
            return None
        if negation.get(pick_b[0]) == pick_a[0]:
            positive, negative = pick_a, pick_b
        elif negation.get(pick_a[0]) == pick_b[0]:
            positive, negative = pick_b, pick_a
        else:
            return None
        # + 0 turns -0 into +0, as the sum does; every other value passes unchanged
        return f"(sel({positive[1]}, {positive[2]}, {negative[2]}) + ZERO)"

    lines = []
    for k in range(fun.n_instructions()):
        op = _NAMES.get(fun.instruction_id(k), str(fun.instruction_id(k)))
        ins, outs = fun.instruction_input(k), fun.instruction_output(k)
        if op == "OP_OUTPUT":
            lines.append(f"{outputs[outs[0]][outs[1]]} = {value(ins[0])};")
            continue
        o = outs[0]
        record = None
        if op in _MASK_OPS:
            line, result_mask = f"{work}m{o} = ({value(ins[0])} {_MASK_OPS[op]} {value(ins[1])});", True
        elif op == "OP_NOT":
            operand = f"~{work}m{ins[0]}" if is_mask[ins[0]] else f"({work}{ins[0]} == ZERO)"
            line, result_mask = f"{work}m{o} = {operand};", True
            record = ("not", current(ins[0])) if is_mask[ins[0]] else None
        elif op in ("OP_AND", "OP_OR"):
            line, result_mask = f"{work}m{o} = ({mask(ins[0])} {'&' if op == 'OP_AND' else '|'} {mask(ins[1])});", True
        elif op == "OP_IF_ELSE_ZERO":  # operands kept in constants of their own, for fused_if_else
            line = (f"const vl {work}c{k} = {mask(ins[0])}; const vd {work}s{k} = {value(ins[1])}; "
                    f"{work}{o} = (vd)({work}c{k} & (vl){work}s{k});")
            result_mask = False
            record = ("select", (current(ins[0]), f"{work}c{k}", f"{work}s{k}")) if is_mask[ins[0]] else None
        elif op == "OP_INPUT":
            line, result_mask = f"{work}{o} = {inputs[ins[0]][ins[1]]};", False
        elif op == "OP_CONST":
            line, result_mask = f"{work}{o} = bcast({_literal(fun.instruction_constant(k))});", False
        elif op == "OP_ADD" and (blend := fused_if_else(ins[0], ins[1])) is not None:
            line, result_mask = f"{work}{o} = {blend};", False
        elif op in _BINARY:
            line, result_mask = f"{work}{o} = {_BINARY[op].format(a=value(ins[0]), b=value(ins[1]))};", False
        elif op in _UNARY:
            line, result_mask = f"{work}{o} = {_UNARY[op].format(a=value(ins[0]))};", False
        else:
            raise NotImplementedError(f"{fun.name()}: no lane-parallel form for CasADi operation {op}")
        lines.append(line)
        is_mask[o] = result_mask
        version[o] += 1
        if record is not None:
            (negation if record[0] == "not" else selected)[current(o)] = record[1]
    return lines


def work_names(fun: ca.Function, work: str = "w") -> str:
    """Declaration of the work variables of :func:`sx_statements`."""
    names = range(max(fun.sz_w(), 1))
    return f"vd {', '.join(f'{work}{i}' for i in names)}; vl {', '.join(f'{work}m{i}' for i in names)};"


_POLY = r"""
/* exp and log on vd, branch-free: fdlibm's e_exp.c / e_log.c (Sun Microsystems, 1993/2004) polynomials */
static const double FD_MAGIC = 0x1.8p52;
static inline __attribute__((always_inline)) vd v_exp(vd x) {
  const vd MAGIC = bcast(FD_MAGIC);
  vd xc = sel(x > bcast(709.782712893383973096), bcast(709.782712893383973096), x);
  xc = sel(xc < bcast(-745.13321910194110842), bcast(-745.13321910194110842), xc);
  vd kd = xc * bcast(1.44269504088896338700e+00) + MAGIC;
  vl k = (vl)kd - (vl)MAGIC;
  kd = kd - MAGIC;
  vd hi = xc - kd * bcast(6.93147180369123816490e-01);
  vd lo = kd * bcast(1.90821492927058770002e-10);
  vd r = hi - lo;
  vd t = r * r;
  vd c = r - t * (bcast(1.66666666666666019037e-01) + t * (bcast(-2.77777777770155933842e-03)
          + t * (bcast(6.61375632143793436117e-05) + t * (bcast(-1.65339022054652515390e-06)
          + t * bcast(4.13813679705723846039e-08)))));
  vd y = ONE - ((lo - (r * c) / (bcast(2.0) - c)) - hi);
  vl k1 = k >> 1, k2 = k - k1;
  vd s1 = (vd)((k1 + 1023) << 52), s2 = (vd)((k2 + 1023) << 52);
  y = y * s1 * s2;
  y = sel(x > bcast(709.782712893383973096), bcast(INFINITY), y);
  y = sel(x < bcast(-745.13321910194110842), ZERO, y);
  return sel(x != x, x, y);
}
static inline __attribute__((always_inline)) vd v_log(vd x) {
  const vd MAGIC = bcast(FD_MAGIC);
  vl sub = (vl)x < (vl)bcast(0x1p-1022);       /* subnormal (or negative: handled below) */
  vd xs = sel(sub, x * bcast(0x1p54), x);
  vl bits = (vl)xs;
  vl hx = bits >> 32;
  vl k = (hx >> 20) - 1023 - (sub & 54);
  hx = hx & 0xfffff;
  vl i = (hx + 0x95f64) & 0x100000;
  vd xn = (vd)(((hx | (i ^ 0x3ff00000)) << 32) | (bits & 0xffffffffLL));
  k = k + (i >> 20);
  vd f = xn - ONE;
  vd dk = (vd)((vl)MAGIC + k) - MAGIC;
  vd s = f / (bcast(2.0) + f);
  vd z = s * s, w = z * z;
  vd t1 = w * (bcast(3.999999999940941908e-01) + w * (bcast(2.222219843214978396e-01) + w * bcast(1.531383769920937332e-01)));
  vd t2 = z * (bcast(6.666666666666735130e-01) + w * (bcast(2.857142874366239149e-01) + w * (bcast(1.818357216161805012e-01)
          + w * bcast(1.479819860511658591e-01))));
  vl big = ((hx - 0x6147a) | (0x6b851 - hx)) > 0;
  vd R = t2 + t1;
  vd hfsq = bcast(0.5) * f * f;
  vd with_h = dk * bcast(6.93147180369123816490e-01) - ((hfsq - (s * (hfsq + R) + dk * bcast(1.90821492927058770002e-10))) - f);
  vd without = dk * bcast(6.93147180369123816490e-01) - ((s * (f - R) - dk * bcast(1.90821492927058770002e-10)) - f);
  vd y = sel(big, with_h, without);
  y = sel(x == bcast(INFINITY), x, y);
  y = sel(x == ZERO, bcast(-INFINITY), y);
  y = sel(x < ZERO, bcast(NAN), y);
  return sel(x != x, x, y);
}
"""


def _prelude(width: int, abi: str, math_kind: str) -> str:
    """Types and helpers: ``vd`` (one register of ``width`` doubles), ``vl`` (its int64 masks), exp/log."""
    lanes = width
    def splat(text):
        return "{" + ", ".join([text] * lanes) + "}"

    if math_kind == "mvec":
        vector_math = f"""
extern vd _ZGV{abi}N{width}v_exp(vd);
extern vd _ZGV{abi}N{width}v_log(vd);
#include <immintrin.h>
static inline int any_lane(vl mask) {{
#if defined(__AVX__) && {lanes} == 4
  return !_mm256_testz_si256((__m256i)mask, (__m256i)mask);
#elif defined(__SSE2__) && {lanes} == 2
  return _mm_movemask_pd((__m128d)mask) != 0;
#else
  long long any = 0; for (int j = 0; j < {lanes}; ++j) any |= mask[j]; return any != 0;
#endif
}}
/* libmvec's vector path covers |x| <= ~708 (exp) and positive normal numbers (log); one lane outside sends
   the whole vector to its scalar fallback, ~6x slower. Such lanes are taken out and done alone: exp is
   exactly 0 below -746, glibc's scalar exp/log elsewhere. */
static inline vd v_exp(vd x) {{
  vl out = (vd)((vl)x & ABS_BITS) > bcast(708.0);
  if (!any_lane(out)) return _ZGV{abi}N{width}v_exp(x);
  vd r = _ZGV{abi}N{width}v_exp(sel(out, ZERO, x));
  for (int j = 0; j < {lanes}; ++j) if (out[j]) r[j] = x[j] < -746.0 ? 0.0 : exp(x[j]);
  return r;
}}
static inline vd v_log(vd x) {{
  vl in = (x >= bcast(0x1p-1022)) & (x <= bcast(0x1.fffffffffffffp1023));
  if (!any_lane(~in)) return _ZGV{abi}N{width}v_log(x);
  vd r = _ZGV{abi}N{width}v_log(sel(in, x, ONE));
  for (int j = 0; j < {lanes}; ++j) if (!in[j]) r[j] = log(x[j]);
  return r;
}}
"""
    elif math_kind == "poly":
        vector_math = _POLY
    else:
        vector_math = """
#define v_exp(X) lanes1(exp, X)
#define v_log(X) lanes1(log, X)
"""
    return f"""#include <math.h>
#include <string.h>
typedef long long casadi_int;
typedef double vd __attribute__((vector_size({8 * lanes})));
typedef long long vl __attribute__((vector_size({8 * lanes})));
static const vd ZERO = {splat("0.0")};
static const vd ONE = {splat("1.0")};
static const vl ONE_BITS = {splat("0x3FF0000000000000LL")};
static const vl ABS_BITS = {splat("0x7FFFFFFFFFFFFFFFLL")};
static inline vd bcast(double a) {{ vd r; for (int j = 0; j < {lanes}; ++j) r[j] = a; return r; }}
static inline vd b2d(vl mask) {{ return (vd)(mask & ONE_BITS); }}
static inline vl truth(vd a) {{ return a != ZERO; }}
static inline vd sel(vl mask, vd a, vd b) {{ return (vd)((mask & (vl)a) | (~mask & (vl)b)); }}
static inline vd lanes1(double (*f)(double), vd a) {{
  vd r; for (int j = 0; j < {lanes}; ++j) r[j] = f(a[j]); return r; }}
static inline vd lanes2(double (*f)(double, double), vd a, vd b) {{
  vd r; for (int j = 0; j < {lanes}; ++j) r[j] = f(a[j], b[j]); return r; }}
{vector_math}"""


def _api(name: str, shapes_in: list[tuple[int, int]], shapes_out: list[tuple[int, int]], names_in: list[str],
         names_out: list[str]) -> str:
    """CasADi's external-function API (as its code generator writes it) around ``NAME_eval``."""
    shapes = [*shapes_in, *shapes_out]
    sparsity = "\n".join(f"static const casadi_int {name}_s{i}[3] = {{{r}, {c}, 1}};" for i, (r, c) in enumerate(shapes))
    n_in, n_out = len(shapes_in), len(shapes_out)

    def switch(cases):
        return "\n".join(f"    case {i}: return {value};" for i, value in enumerate(cases))

    return f"""
{sparsity}
int {name}(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  {name}_eval(arg, res); return 0; }}
int {name}_checkout(void) {{ return 0; }}
void {name}_release(int mem) {{ }}
void {name}_incref(void) {{ }}
void {name}_decref(void) {{ }}
casadi_int {name}_n_in(void) {{ return {n_in}; }}
casadi_int {name}_n_out(void) {{ return {n_out}; }}
double {name}_default_in(casadi_int i) {{ return 0; }}
const char* {name}_name_in(casadi_int i) {{
  switch (i) {{
{switch(f'"{label}"' for label in names_in)}
    default: return 0; }} }}
const char* {name}_name_out(casadi_int i) {{
  switch (i) {{
{switch(f'"{label}"' for label in names_out)}
    default: return 0; }} }}
const casadi_int* {name}_sparsity_in(casadi_int i) {{
  switch (i) {{
{switch(f"{name}_s{i}" for i in range(n_in))}
    default: return 0; }} }}
const casadi_int* {name}_sparsity_out(casadi_int i) {{
  switch (i) {{
{switch(f"{name}_s{n_in + i}" for i in range(n_out))}
    default: return 0; }} }}
int {name}_work(casadi_int *sz_arg, casadi_int* sz_res, casadi_int *sz_iw, casadi_int *sz_w) {{
  if (sz_arg) *sz_arg = {n_in}; if (sz_res) *sz_res = {n_out}; if (sz_iw) *sz_iw = 0; if (sz_w) *sz_w = 0;
  return 0; }}
"""


def function_source(name: str, fun: ca.Function, width: int, abi: str, math_kind: str) -> str:
    """C source of :func:`lane_function`: input ``i`` is ``nnz_in(i) x width``, column j = lane j."""
    n_in, n_out = fun.n_in(), fun.n_out()
    loads = "\n  ".join(f"for (int i = 0; i < {fun.nnz_in(a)}; ++i) for (int j = 0; j < {width}; ++j) "
                        f"in{a}[i][j] = arg[{a}] ? arg[{a}][j * {fun.nnz_in(a)} + i] : 0.0;" for a in range(n_in))
    stores = "\n  ".join(f"if (res[{r}]) for (int i = 0; i < {fun.nnz_out(r)}; ++i) for (int j = 0; j < {width}; ++j) "
                         f"res[{r}][j * {fun.nnz_out(r)} + i] = out{r}[i][j];" for r in range(n_out))
    arrays = " ".join(f"vd in{a}[{max(fun.nnz_in(a), 1)}];" for a in range(n_in)) + " " + " ".join(
        f"vd out{r}[{max(fun.nnz_out(r), 1)}];" for r in range(n_out))
    body = sx_statements(fun, [[f"in{a}[{i}]" for i in range(fun.nnz_in(a))] for a in range(n_in)],
                         [[f"out{r}[{i}]" for i in range(fun.nnz_out(r))] for r in range(n_out)])
    body_text = "\n  ".join(body)
    return _prelude(width, abi, math_kind) + f"""
static void {name}_eval(const double** arg, double** res) {{
  {arrays}
  {work_names(fun)}
  {loads}
  {body_text}
  {stores}
}}
""" + _api(name, [(fun.nnz_in(a), width) for a in range(n_in)], [(fun.nnz_out(r), width) for r in range(n_out)],
           [fun.name_in(a) for a in range(n_in)], [fun.name_out(r) for r in range(n_out)])


def record_capacity(n_samples: int) -> int:
    """Samples a kernel is built for: the next power of two, at least 256 (records of any length up
    to it share one library; the kernel runs over the first ``count`` samples)."""
    return max(256, 1 << (int(n_samples) - 1).bit_length())


def rollout_cost_source(name: str, prepare: ca.Function, step: ca.Function, capacity: int, width: int,
                        groups: int, abi: str, math_kind: str) -> str:
    """C source of :func:`lane_rollout_cost`'s kernel: ``groups`` vectors of ``width`` lanes, ``u`` and
    ``y`` of ``capacity`` samples of which the first ``count`` (the fifth input) are used.

    The groups' statements are interleaved one by one, so that the CPU finds independent work
    (another group's) next to each long dependency chain (``log``, ``exp``, division).
    """
    dim, n_shared = prepare.nnz_in(0), prepare.nnz_in(1)
    n_p, n_x = prepare.nnz_out(0), step.nnz_in(0)
    lanes = width * groups
    body_step, declarations = [], []
    for g in range(groups):
        declarations.append(work_names(step, f"w{g}_"))
        body_step.append(sx_statements(
            step, [[f"x[{g}][{i}]" for i in range(n_x)], [f"p[{g}][{i}]" for i in range(n_p)], ["uk"], ["yk"],
                   [f"acc[{g}]"]],
            [[f"x_next[{g}][{i}]" for i in range(n_x)], [f"acc[{g}]"]], f"w{g}_"))
    interleaved = [line for lines in zip(*body_step) for line in lines]
    body_prepare = sx_statements(prepare, [[f"th[g][{i}]" for i in range(dim)],
                                           [f"bcast(arg[1][{i}])" for i in range(n_shared)]],
                                 [[f"p[g][{i}]" for i in range(n_p)]], "w")
    indent = "\n    "
    return _prelude(width, abi, math_kind) + f"""
static inline __attribute__((always_inline)) void {name}_step(vd x[{groups}][{n_x}], vd p[{groups}][{n_p}],
                                                             vd uk, vd yk, vd acc[{groups}]) {{
  vd x_next[{groups}][{n_x}];
  {indent.join(declarations)}
  {indent.join(interleaved)}
  memcpy(x, x_next, sizeof x_next);
}}

static void {name}_eval(const double** arg, double** res) {{
  /* arg: theta (dim x {lanes}, column j = lane j), shared, u, y (1 x {capacity}), count; res: cost (1 x {lanes}) */
  vd th[{groups}][{dim}], p[{groups}][{n_p}], x[{groups}][{n_x}], acc[{groups}];
  for (int g = 0; g < {groups}; ++g) {{
    for (int i = 0; i < {dim}; ++i)
      for (int j = 0; j < {width}; ++j) th[g][i][j] = arg[0] ? arg[0][(g * {width} + j) * {dim} + i] : 0.0;
    {work_names(prepare, "w")}
    {indent.join(body_prepare)}
    for (int i = 0; i < {n_x}; ++i) x[g][i] = ZERO;
    acc[g] = ZERO;
  }}
  const double* u = arg[2];
  const double* y = arg[3];
  long count = arg[4] ? (long)arg[4][0] : 0;
  if (count > {capacity}) count = {capacity};
  if (count < 0) count = 0;
  for (long k = 0; k < count; ++k) {name}_step(x, p, bcast(u ? u[k] : 0.0), bcast(y ? y[k] : 0.0), acc);
  if (res[0])
    for (int g = 0; g < {groups}; ++g)
      for (int j = 0; j < {width}; ++j) res[0][g * {width} + j] = acc[g][j] / (double)count;
}}
""" + _api(name, [(dim, lanes), (n_shared, 1), (1, capacity), (1, capacity), (1, 1)], [(1, lanes)],
           ["theta", "shared", "u", "y", "count"], ["cost"])


def vector_isa() -> str:
    """``"avx2"`` where the CPU has AVX2 (``/proc/cpuinfo``), else ``"sse2"`` (every x86-64).

    ``WORKBENCH_LANES_ISA=sse2`` forces two-lane SSE2 code (tests use it on AVX2 machines).
    """
    forced = os.environ.get("WORKBENCH_LANES_ISA", "")
    if forced:
        if forced not in _HARDWARE:
            raise ValueError(f"WORKBENCH_LANES_ISA: one of {sorted(_HARDWARE)}, got {forced!r}")
        return forced
    try:
        flags = Path("/proc/cpuinfo").read_text().split("flags", 1)[1].split("\n", 1)[0].split()
    except (OSError, IndexError):
        return "sse2"
    return "avx2" if "avx2" in flags else "sse2"


def enabled() -> bool:
    """Whether lane-parallel kernels are built here: an x86-64 CPU (the kernels use its vector
    extensions and glibc's libmvec names), a C compiler, and no ``WORKBENCH_NO_LANES=1``."""
    return (platform.machine().lower() in ("x86_64", "amd64") and compiler() is not None
            and os.environ.get("WORKBENCH_NO_LANES", "") in ("", "0"))


def _build(source: str, name: str, flags: tuple[str, ...], libraries: tuple[str, ...]) -> Path:
    cc = compiler()
    identity = hashlib.sha256((source + cc + " ".join(flags + libraries)).encode()).hexdigest()[:24]
    folder = cache_dir()
    library = folder / f"{name}_{identity}.so"
    if not library.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as build:
            path = Path(build) / f"{name}.c"
            path.write_text(source)
            partial = Path(build) / (library.name + ".part")
            subprocess.run([cc, *flags, "-fPIC", "-shared", str(path), "-o", str(partial), *libraries, "-lm"],
                           check=True, capture_output=True, text=True, timeout=600)
            os.replace(partial, library)
    return library


def _kinds(math_kind: str) -> tuple[str, ...]:
    return ("mvec", "poly") if math_kind == "auto" else (math_kind,)


def _build_args(kind: str, isa: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """gcc flags and libraries of a kernel with ``kind`` math for ``isa``."""
    return FLAGS + _HARDWARE[isa][2], ("-lmvec",) if kind == "mvec" else ()


def _load(name: str, make_source, math_kind: str, isa: str):
    """Build ``make_source(width, abi, kind)`` for the first math kind that compiles; ``(Function, kind)``."""
    width, abi, _ = _HARDWARE[isa]
    errors = []
    for kind in _kinds(math_kind):
        try:
            source = make_source(width, abi, kind)
        except NotImplementedError as error:
            warnings.warn(f"{error}; using CasADi's scalar code")
            return None, None
        try:
            library = _build(source, name, *_build_args(kind, isa))
            return ca.external(name, str(library)), kind
        except (OSError, subprocess.SubprocessError, RuntimeError) as error:
            errors.append(f"{kind}: {(getattr(error, 'stderr', '') or str(error)).strip()[:200]}")
    warnings.warn(f"building the lane-parallel {name} failed, using CasADi's scalar code: {'; '.join(errors)}")
    return None, None


def prebuild_rollout_costs(kernels, math_kind: str = "auto", workers: int | None = None) -> None:
    """Compile, concurrently, the libraries :func:`lane_rollout_cost` will load for ``kernels``.

    Compiling one kernel takes gcc 1-3 s; a search over block counts needs several. This builds them
    side by side (``workers``, default one per CPU) into the cache, so the later calls only load.
    Failures are left for :func:`lane_rollout_cost` to report (it retries and falls back).

    Parameters
    ----------
    kernels : iterable of (name, prepare, step, n_samples, lanes)
        Arguments of :func:`lane_rollout_cost`.
    """
    _check_math(math_kind)
    if not enabled():
        return
    isa = vector_isa()
    width, abi, _ = _HARDWARE[isa]
    kind = _kinds(math_kind)[0]
    jobs = []
    for name, prepare, step, n_samples, lanes in kernels:
        c_name, capacity, groups = _rollout_plan(name, n_samples, lanes, isa)
        try:
            source = rollout_cost_source(c_name, prepare, step, capacity, width, groups, abi, kind)
        except NotImplementedError:
            continue
        jobs.append((source, c_name, *_build_args(kind, isa)))

    def build(job):
        try:
            _build(*job)
        except (OSError, subprocess.SubprocessError):
            pass

    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        list(pool.map(build, jobs))


def _check_math(math_kind: str) -> None:
    if math_kind not in ("auto", "mvec", "poly", "libm"):
        raise ValueError(f"math_kind: 'auto', 'mvec', 'poly' or 'libm', got {math_kind!r}")


def _rollout_plan(name: str, n_samples: int, lanes: int, isa: str) -> tuple[str, int, int]:
    """C name, record capacity and register groups of a rollout kernel (``lanes`` 0: two registers)."""
    width = _HARDWARE[isa][0]
    lanes = int(lanes) or 2 * width
    if lanes % width:
        raise ValueError(f"lanes: must be a multiple of the vector width {width} ({isa}), got {lanes}")
    capacity = record_capacity(n_samples)
    return f"{name}_c{capacity}", capacity, lanes // width


@lru_cache(maxsize=32)
def _rollout_kernel(c_name: str, prepare_text: str, step_text: str, capacity: int, groups: int, math_kind: str,
                    isa: str):
    prepare, step = ca.Function.deserialize(prepare_text), ca.Function.deserialize(step_text)
    return _load(c_name, lambda w, abi, kind: rollout_cost_source(c_name, prepare, step, capacity, w, groups, abi,
                                                                   kind), math_kind, isa)


def _for_record(kernel: ca.Function, name: str, n_samples: int) -> ca.Function:
    """``kernel`` (records of its capacity) as a Function of ``n_samples``-long ``u`` and ``y``."""
    capacity = kernel.size2_in(2)
    theta = ca.MX.sym("theta", kernel.sparsity_in(0))
    shared = ca.MX.sym("shared", kernel.sparsity_in(1))
    u, y = ca.MX.sym("u", 1, n_samples), ca.MX.sym("y", 1, n_samples)
    pad = ca.DM.zeros(1, capacity - n_samples)
    cost = kernel(theta, shared, ca.horzcat(u, pad), ca.horzcat(y, pad), n_samples)
    return ca.Function(name, [theta, shared, u, y], [cost], ["theta", "shared", "u", "y"], ["cost"])


def lane_rollout_cost(name: str, prepare: ca.Function, step: ca.Function, n_samples: int, lanes: int = 0,
                      math_kind: str = "auto") -> tuple[ca.Function | None, str | None]:
    """A compiled lane-parallel rollout cost, or ``(None, None)`` where it cannot be built here.

    Parameters
    ----------
    name : str
        C identifier of the Function.
    prepare : casadi.Function
        SX, ``(theta (dim), shared (ns)) -> p (np)``: a lane's parameters from its decision vector.
    step : casadi.Function
        SX, ``(x (nx), p, u_k, y_k, acc) -> (x_next, acc_next)``: one sample and the running cost.
    n_samples : int
        Samples ``n`` of ``u`` and ``y``.
    lanes : int, optional
        Particles per call (a multiple of the vector width); default two registers' worth (8 with
        AVX2), so two independent dependency chains overlap.
    math_kind : {"auto", "mvec", "poly", "libm"}
        ``exp``/``log`` from glibc's libmvec, from the branch-free fdlibm polynomials of this
        module (within 1 ulp of glibc), or scalar libm per lane (bit-identical to CasADi);
        ``"auto"``: libmvec, else the polynomials.

    Returns
    -------
    (casadi.Function or None, str or None)
        ``(theta (dim x lanes), shared, u (1 x n), y (1 x n)) -> cost (1 x lanes)`` with
        ``cost_j = acc_n / n`` for lane j, and the math used.
    """
    _check_math(math_kind)
    if not enabled():
        return None, None
    isa = vector_isa()
    c_name, capacity, groups = _rollout_plan(name, n_samples, lanes, isa)
    kernel, kind = _rollout_kernel(c_name, prepare.serialize(), step.serialize(), capacity, groups, math_kind, isa)
    return (None, None) if kernel is None else (_for_record(kernel, name, int(n_samples)), kind)


@lru_cache(maxsize=32)
def _function_kernel(text: str, math_kind: str, isa: str):
    fun = ca.Function.deserialize(text)
    name = f"{fun.name()}_lanes"
    return _load(name, lambda w, abi, kind: function_source(name, fun, w, abi, kind), math_kind, isa)


def lane_function(fun: ca.Function, math_kind: str = "auto") -> tuple[ca.Function | None, str | None]:
    """``fun`` evaluated one vector register of lanes at a time, or ``(None, None)`` where it cannot be built.

    Returns
    -------
    (casadi.Function or None, str or None)
        Input ``i`` is ``(fun.nnz_in(i) x width)`` and output ``j`` ``(fun.nnz_out(j) x width)``
        (column ``k`` = lane ``k``, ``width`` = :func:`lane_width`); map it for more columns.
    """
    _check_math(math_kind)
    if not enabled():
        return None, None
    return _function_kernel(fun.serialize(), math_kind, vector_isa())


def lane_width() -> int:
    """Doubles per vector register on this CPU (4 with AVX2, else 2)."""
    return _HARDWARE[vector_isa()][0]
