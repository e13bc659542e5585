"""Finite-element assembly shared by every continuum solver: Numba element loops, CSR scatter.

scikit-fem gives the mesh, the basis, the quadrature points and weights and the values and
gradients of the basis functions; this module turns them into matrices and vectors. Every
operator is written through one array, the **generalised gradient** ``B`` of shape
``(ne, nq, k, nbf)``: ``B[e, q, :, a]`` are the ``k`` quantities that basis function ``a`` of
element ``e`` contributes at quadrature point ``q``. With the integration weights ``dx``
(``(ne, nq)``, the volume weight, e.g. ``2 pi r`` or ``r``, included) the three operations are ::

    matrix:  K[i(a), i(b)] += sum_q dx_q  B_q[:, a] . D_q B_q[:, b]       D_q (k, k)
    vector:  f[i(a)]       += sum_q dx_q  B_q[:, a] . s_q                 s_q (k,)
    gather:  g_q            = sum_a B_q[:, a] u[i(a)]                     g_q (k,)

with ``i(a) = edofs[e, a]``; rows of ``K`` are test functions, columns trial functions.

- Elasticity: ``B`` is the strain-displacement matrix (Voigt rows ``xx, yy, zz, xy``), ``D`` the
  material tangent, ``s`` the stress; gather gives the strain.
- A scalar field ``u`` (:meth:`Assembler.scalar`): the rows are ``(d/dx_1, ..., d/dx_dim, 1)``
  of each basis function, so ``D = [[A, b], [c^T, m]]`` is the form
  ``grad v . A grad u + (b . grad v) u + v (c . grad u) + m v u`` and ``s = [flux, source]`` is
  ``flux . grad v + source v``; gather gives ``(grad u, u)``.
- Several scalar fields on one basis (:meth:`Assembler.coupled`): ``B`` block-diagonal, one
  block of rows per field; a coupled Jacobian is one assembly.

The CSR pattern of ``K`` and the slot of every element-matrix entry are found once per
assembler (a counting sort by row), so an assembly is one pass over the elements with no
sorting and no COO intermediate.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sp
import skfem as fe

__all__ = ["Assembler", "csr_pattern"]


@numba.njit(cache=True)
def _csr_pattern_kernel(edofs, n):
    ne, nb = edofs.shape
    m = ne * nb * nb
    start = np.zeros(n + 1, np.int64)
    for e in range(ne):
        for a in range(nb):
            start[edofs[e, a] + 1] += nb
    for r in range(n):
        start[r + 1] += start[r]
    pos = start[:-1].copy()
    bcol = np.empty(m, np.int64)
    bidx = np.empty(m, np.int64)
    for e in range(ne):
        for a in range(nb):
            r = edofs[e, a]
            p = pos[r]
            for c in range(nb):
                bcol[p + c] = edofs[e, c]
                bidx[p + c] = (e * nb + a) * nb + c
            pos[r] = p + nb
    indptr = np.zeros(n + 1, np.int64)
    indices = np.empty(m, np.int32)
    inv = np.empty(m, np.int64)
    nnz = 0
    for r in range(n):
        s0, s1 = start[r], start[r + 1]
        order = np.argsort(bcol[s0:s1])
        last = -1
        for k in order:
            c = bcol[s0 + k]
            if c != last:
                indices[nnz] = c
                nnz += 1
                last = c
            inv[bidx[s0 + k]] = nnz - 1
        indptr[r + 1] = nnz
    return indptr, indices[:nnz].copy(), inv


def csr_pattern(edofs: np.ndarray, n: int):
    """CSR sparsity pattern of a finite-element matrix and the scatter map of its
    element matrices.

    Parameters
    ----------
    edofs : ndarray of int, (ne, nbf)
        Global DOFs of every element.
    n : int
        Number of global DOFs.

    Returns
    -------
    indptr : ndarray of int64, (n + 1,)
    indices : ndarray of int32, (nnz,)
        Column indices, sorted within each row.
    inv : ndarray of int64, (ne * nbf * nbf,)
        Slot in the CSR data of entry ``(e, a, b)`` of the element matrices (C order), so
        that ``np.bincount(inv, Ke.ravel(), minlength=nnz)`` is the assembled data.

    Notes
    -----
    The entries are bucketed by row (a counting sort) and each row's few columns are
    sorted on their own: O(nnz_elements) work and memory, where a global sort of the
    (row, col) keys costs O(n log n) and dominated the set-up of large meshes.
    """
    edofs = np.ascontiguousarray(edofs, dtype=np.int64)
    if edofs.ndim != 2 or (edofs.size and (edofs.min() < 0 or edofs.max() >= n)):
        raise ValueError(f"edofs must be (ne, nbf) DOF indices in [0, {n}); got {edofs.shape}")
    indptr, indices, inv = _csr_pattern_kernel(edofs, int(n))
    if indptr[-1] < np.iinfo(np.int32).max:
        indptr = indptr.astype(np.int32)
    return indptr, indices, inv


@numba.njit(cache=True)
def _matrix_kernel(B, D, dx, inv, nnz):
    """CSR data of sum_q dx B^T D B; D is (ne, nq, k, k) or (1, 1, k, k) (one for all)."""
    ne, nq, k, nb = B.shape
    one = D.shape[0] == 1
    data = np.zeros(nnz)
    DB = np.empty((k, nb))
    Ke = np.empty((nb, nb))
    for e in range(ne):
        Ke[:] = 0.0
        for q in range(nq):
            Dq = D[0, 0] if one else D[e, q]
            w = dx[e, q]
            DB[:] = 0.0
            for j in range(k):
                for b in range(nb):
                    Bjb = B[e, q, j, b]
                    if Bjb != 0.0:
                        for i in range(k):
                            DB[i, b] += Dq[i, j] * Bjb
            for i in range(k):
                for b in range(nb):
                    DB[i, b] *= w
            for a in range(nb):
                for i in range(k):
                    Bia = B[e, q, i, a]
                    if Bia != 0.0:
                        for b in range(nb):
                            Ke[a, b] += Bia * DB[i, b]
        base = e * nb * nb
        for a in range(nb):
            for b in range(nb):
                data[inv[base + a * nb + b]] += Ke[a, b]
    return data


@numba.njit(cache=True)
def _vector_kernel(B, s, dx, edofs, n):
    """Global vector of sum_q dx B^T s."""
    ne, nq, k, nb = B.shape
    f = np.zeros(n)
    fe_ = np.empty(nb)
    t = np.empty(nb)
    for e in range(ne):
        fe_[:] = 0.0
        for q in range(nq):
            t[:] = 0.0
            for i in range(k):
                sq = s[e, q, i]
                if sq != 0.0:
                    for a in range(nb):
                        t[a] += B[e, q, i, a] * sq
            for a in range(nb):
                fe_[a] += dx[e, q] * t[a]
        for a in range(nb):
            f[edofs[e, a]] += fe_[a]
    return f


@numba.njit(cache=True)
def _gather_kernel(B, edofs, u):
    """(ne, nq, k) values sum_a B[:, a] u[edofs[a]] at the quadrature points."""
    ne, nq, k, nb = B.shape
    g = np.empty((ne, nq, k))
    ue = np.empty(nb)
    for e in range(ne):
        for a in range(nb):
            ue[a] = u[edofs[e, a]]
        for q in range(nq):
            for i in range(k):
                acc = 0.0
                for a in range(nb):
                    acc += B[e, q, i, a] * ue[a]
                g[e, q, i] = acc
    return g


class Assembler:
    """Matrices and vectors of one generalised gradient ``B`` (see the module docstring).

    Parameters
    ----------
    B : ndarray, (ne, nq, k, nbf)
        Generalised gradient of every basis function at every quadrature point (units of
        the basis functions per m for gradient rows, 1 for value rows).
    dx : ndarray, (ne, nq)
        Quadrature weights times the Jacobian and the volume weight (m^dim, or m^3 with
        ``2 pi r``).
    edofs : ndarray of int, (ne, nbf)
        Global DOFs of every element's basis functions.
    n : int
        Number of global DOFs.

    Notes
    -----
    The CSR pattern is built on the first :meth:`matrix` call (an assembler that only makes
    vectors, e.g. a traction on facets, never builds it).
    """

    def __init__(self, B: np.ndarray, dx: np.ndarray, edofs: np.ndarray, n: int):
        self.B = np.ascontiguousarray(B, dtype=float)
        self.dx = np.ascontiguousarray(dx, dtype=float)
        self.edofs = np.ascontiguousarray(edofs, dtype=np.int64)
        self.n = int(n)
        self.ne, self.nq, self.k, self.nbf = self.B.shape
        if self.dx.shape != (self.ne, self.nq) or self.edofs.shape != (self.ne, self.nbf):
            raise ValueError(
                f"B {self.B.shape}, dx {self.dx.shape} and edofs {self.edofs.shape} disagree"
            )
        self._pattern = None

    @classmethod
    def scalar(cls, basis: fe.CellBasis) -> Assembler:
        """Assembler of a scalar H1 basis: rows ``(d/dx_1, ..., d/dx_dim, value)``, weights
        ``basis.dx`` (a volume weight such as ``r`` goes into the coefficients).

        Parameters
        ----------
        basis : skfem.CellBasis
            Scalar Lagrange basis (line or triangle, any order).
        """
        dim = basis.mesh.dim()
        nbf = len(basis.basis)
        B = np.empty((basis.nelems, basis.X.shape[-1], dim + 1, nbf))
        for a, (phi,) in enumerate(basis.basis):
            g = phi.grad  # (dim, ne, nq)
            for i in range(dim):
                B[:, :, i, a] = g[i]
            B[:, :, dim, a] = np.asarray(phi)
        return cls(B, basis.dx, basis.element_dofs.T, basis.N)

    @classmethod
    def values(cls, basis: fe.AbstractBasis, dx: np.ndarray | None = None) -> Assembler:
        """Assembler whose rows are the value components of ``basis``'s functions (one row
        for a scalar basis, one per component for a vector one).

        Parameters
        ----------
        basis : skfem.CellBasis or skfem.FacetBasis
            On a facet basis the elements are the facets and ``edofs`` the DOFs of the
            element each facet belongs to.
        dx : ndarray (ne, nq), optional
            Integration weights; default ``basis.dx`` (pass ``basis.dx * 2 pi r`` in
            axisymmetry).
        """
        vals = [np.asarray(phi) for (phi,) in basis.basis]
        vals = [v[None] if v.ndim == 2 else v for v in vals]  # (ncomp, ne, nq)
        B = np.stack(vals, axis=-1).transpose(1, 2, 0, 3)  # (ne, nq, ncomp, nbf)
        return cls(B, basis.dx if dx is None else dx, basis.element_dofs.T, basis.N)

    @classmethod
    def coupled(cls, asm: Assembler, fields: int) -> Assembler:
        """Assembler of ``fields`` unknowns that each live on ``asm``'s basis.

        The global vector is the fields one after the other (field ``m`` at DOFs
        ``m * asm.n + i``); ``B`` is block-diagonal with ``asm.k`` rows per field, so ``D`` and
        ``s`` are ``(fields * k)``-blocked the same way.
        """
        k, nb = asm.k, asm.nbf
        B = np.zeros((asm.ne, asm.nq, fields * k, fields * nb))
        for m in range(fields):
            B[:, :, m * k : (m + 1) * k, m * nb : (m + 1) * nb] = asm.B
        edofs = np.concatenate([asm.edofs + m * asm.n for m in range(fields)], axis=1)
        return cls(B, asm.dx, edofs, fields * asm.n)

    @property
    def pattern(self):
        """``(indptr, indices, inv)`` of :func:`csr_pattern`, built once."""
        if self._pattern is None:
            self._pattern = csr_pattern(self.edofs, self.n)
        return self._pattern

    def matrix(self, D: np.ndarray) -> sp.csr_matrix:
        """``K = int B^T D B dx`` as CSR, from ``D`` of shape (k, k) or (ne, nq, k, k)."""
        D = np.asarray(D, dtype=float)
        if D.shape == (self.k, self.k):
            D = D[None, None]
        elif D.shape != (self.ne, self.nq, self.k, self.k):
            D = np.broadcast_to(D, (self.ne, self.nq, self.k, self.k))
        indptr, indices, inv = self.pattern
        data = _matrix_kernel(self.B, np.ascontiguousarray(D), self.dx, inv, indices.size)
        return sp.csr_matrix((data, indices, indptr), shape=(self.n, self.n))

    def vector(self, s: np.ndarray) -> np.ndarray:
        """``f = int B^T s dx``, (n,), from ``s`` of shape (ne, nq, k)."""
        s = np.ascontiguousarray(np.broadcast_to(s, (self.ne, self.nq, self.k)), dtype=float)
        return _vector_kernel(self.B, s, self.dx, self.edofs, self.n)

    def gather(self, u: np.ndarray) -> np.ndarray:
        """``B u`` at the quadrature points, (ne, nq, k)."""
        return _gather_kernel(self.B, self.edofs, np.ascontiguousarray(u, dtype=float))

    def project(self, values: np.ndarray) -> np.ndarray:
        """L2 projection onto the basis of a scalar assembler's value row.

        ``values`` (ne, nq) at the quadrature points; solves ``M x = int values phi dx`` with
        the mass matrix ``M`` (SuperLU, :func:`continuum.linalg.lu_solve`), as
        ``skfem.CellBasis.project`` does.
        """
        k = self.k
        D = np.zeros((k, k))
        D[-1, -1] = 1.0
        s = np.zeros((self.ne, self.nq, k))
        s[:, :, -1] = values
        from continuum.linalg import lu_solve

        return lu_solve(self.matrix(D), self.vector(s))
