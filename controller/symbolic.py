"""CasADi symbols that numpy's object arrays carry, so plant.kinematics and plant.dynamics run on symbols: the
one model, evaluated numerically by the plant and symbolically by the planner's NLP and the LQR gain schedule."""

from __future__ import annotations


def casadi():
    """The casadi module, imported on first use (importing the planner or the LQR stays cheap)."""
    import casadi as ca
    try:
        ca.GlobalOptions.setNumpyMode(-1)  # numpy on casadi values: the legacy behaviour, silently
    except AttributeError:
        pass
    return ca


class Sym:
    """A CasADi scalar as an element of numpy object arrays, so plant.kinematics/dynamics run on symbols
    (numpy's ufuncs on object arrays call these methods: np.cos(a) -> a.cos())."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x

    @staticmethod
    def v(o):
        return o.x if isinstance(o, Sym) else o

    def __add__(self, o): return Sym(self.x + Sym.v(o))  # noqa: E704
    def __radd__(self, o): return Sym(Sym.v(o) + self.x)  # noqa: E704
    def __sub__(self, o): return Sym(self.x - Sym.v(o))  # noqa: E704
    def __rsub__(self, o): return Sym(Sym.v(o) - self.x)  # noqa: E704
    def __mul__(self, o): return Sym(self.x * Sym.v(o))  # noqa: E704
    def __rmul__(self, o): return Sym(Sym.v(o) * self.x)  # noqa: E704
    def __truediv__(self, o): return Sym(self.x / Sym.v(o))  # noqa: E704
    def __rtruediv__(self, o): return Sym(Sym.v(o) / self.x)  # noqa: E704
    def __pow__(self, o): return Sym(self.x ** Sym.v(o))  # noqa: E704
    def __neg__(self): return Sym(-self.x)  # noqa: E704
    def __pos__(self): return self  # noqa: E704

    def cos(self): return Sym(casadi().cos(self.x))  # noqa: E704
    def sin(self): return Sym(casadi().sin(self.x))  # noqa: E704
    def tanh(self): return Sym(casadi().tanh(self.x))  # noqa: E704
    def sqrt(self): return Sym(casadi().sqrt(self.x))  # noqa: E704
    def arccos(self): return Sym(casadi().acos(self.x))  # noqa: E704
    def arctan2(self, o): return Sym(casadi().atan2(self.x, Sym.v(o)))  # noqa: E704


__all__ = ["casadi", "Sym"]
