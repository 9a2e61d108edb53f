"""The layout of the error state: which entry of the state vector is which, as named contiguous blocks.

The RAPINS error model (`ins.error_model`) defines the INS block (position, velocity, attitude) and the sensor
blocks (gyro, accelerometer, log and current, gravimeter bias); a fusion that carries the processed gravimeter noise
as a shaping-filter state appends a gravimeter-noise block (`StateLayout.with_gravimeter_noise`), and an estimator
that carries the map error as a state appends a map-error block after it (`StateLayout.with_map_error`). Every
module that indexes the state asks the layout, so that no state index is written as a number anywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class StateLayout:
    """Named contiguous blocks of an error-state vector.

    Parameters
    ----------
    blocks : tuple of (block name, state names, state units)
        The blocks in state order; every state name is unique. The units are the engineering units of the states
        (``m``, ``m/s``, ``arcsec``, ``arcmin``, ``deg/h``, ``ppm``, ``ug``, ``mGal``).

    Attributes
    ----------
    names, units : tuple of str
        Every state's name and unit, in state order.
    size : int
        The number of states.
    """

    blocks: tuple
    names: tuple = field(init=False)
    units: tuple = field(init=False)
    _slices: dict = field(init=False, repr=False, compare=False)
    _index: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        blocks = tuple((str(b), tuple(n), tuple(u)) for b, n, u in self.blocks)
        names, units, slices, start = [], [], {}, 0
        for b, n, u in blocks:
            if len(n) != len(u):
                raise ValueError(f"state block {b!r} has {len(n)} names and {len(u)} units")
            if b in slices:
                raise ValueError(f"state block {b!r} appears twice")
            slices[b] = slice(start, start + len(n))
            start += len(n)
            names += n
            units += u
        if len(set(names)) != len(names):
            raise ValueError(f"state names must be unique, got {names}")
        object.__setattr__(self, "blocks", blocks)
        object.__setattr__(self, "names", tuple(names))
        object.__setattr__(self, "units", tuple(units))
        object.__setattr__(self, "_slices", slices)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    @property
    def size(self) -> int:
        """Number of states."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of one state in the state vector.

        Parameters
        ----------
        name : str
            A state name of the layout (e.g. ``"dN"``); KeyError if the layout has none by that name.

        Returns
        -------
        int
            Its index, 0-based.
        """
        return self._index[name]

    def block(self, name: str) -> slice:
        """Slice of one block in the state vector.

        Parameters
        ----------
        name : str
            A block name (``"position"``, ``"velocity"``, ..., ``"map_error"``).

        Returns
        -------
        slice
            Its states; an empty slice at the end of the vector for a block the layout lacks.
        """
        return self._slices.get(name, slice(self.size, self.size))

    def with_map_error(self, names: tuple, units: tuple) -> "StateLayout":
        """This layout with a map-error block appended.

        Parameters
        ----------
        names, units : tuple of str
            The map-error states' names and engineering units (e.g. ``("emap",)``, ``("mGal",)``).

        Returns
        -------
        StateLayout
            A new layout; this one is unchanged.
        """
        return StateLayout(self.blocks + (("map_error", tuple(names), tuple(units)),))

    def with_gravimeter_noise(self, order: int) -> "StateLayout":
        """This layout with a gravimeter-noise block appended: the states of the shaping filter of the processed
        gravimeter noise (`estimation.gravimeter_noise`), ``gn1`` .. ``gnN`` in mGal, the last one its output.

        Parameters
        ----------
        order : int
            N, the number of first-order sections of the gravimeter's processing filter (>= 1).

        Returns
        -------
        StateLayout
            A new layout; this one is unchanged. ValueError if this one already has a map-error block (the map
            error stays the last block) or `order` < 1.
        """
        if self.map_error.stop > self.map_error.start:
            raise ValueError("the gravimeter-noise block goes before the map-error block")
        if int(order) < 1:
            raise ValueError(f"the gravimeter-noise block needs at least one state, got {order}")
        names = tuple(f"gn{i + 1}" for i in range(int(order)))
        return StateLayout(self.blocks + (("gravimeter_noise", names, ("mGal",) * len(names)),))

    # the blocks
    position = property(lambda self: self.block("position"), doc="dN, dE [m].")
    velocity = property(lambda self: self.block("velocity"), doc="dVE, dVN [m/s].")
    attitude = property(lambda self: self.block("attitude"), doc="phiE, phiN [arcsec], phiU [arcmin].")
    gyro_bias = property(lambda self: self.block("gyro_bias"), doc="bgx, bgy, bgz [deg/h] (constant + Wiener).")
    gyro_markov = property(lambda self: self.block("gyro_markov"), doc="mgx, mgy, mgz [deg/h] (Gauss-Markov).")
    gyro_scale = property(lambda self: self.block("gyro_scale"), doc="sgx, sgy, sgz [ppm].")
    accel_bias = property(lambda self: self.block("accel_bias"), doc="bax, bay [ug].")
    accel_scale = property(lambda self: self.block("accel_scale"), doc="sax, say [ppm].")
    current = property(lambda self: self.block("current"), doc="cE, cN [m/s] (sea current).")
    log_scale = property(lambda self: self.block("log_scale"), doc="slog [ppm].")
    gravimeter_bias = property(lambda self: self.block("gravimeter_bias"), doc="bgrav [mGal].")
    gravimeter_noise = property(lambda self: self.block("gravimeter_noise"),
                                doc="gn1 .. gnN [mGal]: the processed gravimeter noise's shaping filter (may be "
                                    "empty).")
    map_error = property(lambda self: self.block("map_error"), doc="The map-error states [mGal, ...] (may be "
                                                                   "empty).")

    # single states every consumer needs
    north = property(lambda self: self.position.start, doc="Index of dN, the north position error [m].")
    east = property(lambda self: self.position.start + 1, doc="Index of dE, the east position error [m].")
    vel_e = property(lambda self: self.velocity.start, doc="Index of dVE [m/s].")
    vel_n = property(lambda self: self.velocity.start + 1, doc="Index of dVN [m/s].")
    bgrav = property(lambda self: self.gravimeter_bias.start, doc="Index of the gravimeter bias [mGal].")
    emap = property(lambda self: self.map_error.start, doc="Index of the (first) map-error state [mGal].")
    gravimeter_noise_output = property(lambda self: self.gravimeter_noise.stop - 1,
                                       doc="Index of gnN, the shaping filter's output: the processed noise [mGal] "
                                           "(only with a gravimeter-noise block).")

    @property
    def ins_states(self) -> slice:
        """The INS and sensor states (and the gravimeter-noise block, if any): everything before the map-error
        block."""
        return slice(0, self.map_error.start)

    @property
    def horizontal(self) -> list:
        """[north, east]: the horizontal position errors, for fancy indexing."""
        return [self.north, self.east]


# The RAPINS error model's 24 states (ins.error_model's module docstring gives their equations).
INS = StateLayout((
    ("position", ("dN", "dE"), ("m", "m")),
    ("velocity", ("dVE", "dVN"), ("m/s", "m/s")),
    ("attitude", ("phiE", "phiN", "phiU"), ("arcsec", "arcsec", "arcmin")),
    ("gyro_bias", ("bgx", "bgy", "bgz"), ("deg/h",) * 3),
    ("gyro_markov", ("mgx", "mgy", "mgz"), ("deg/h",) * 3),
    ("gyro_scale", ("sgx", "sgy", "sgz"), ("ppm",) * 3),
    ("accel_bias", ("bax", "bay"), ("ug", "ug")),
    ("accel_scale", ("sax", "say"), ("ppm", "ppm")),
    ("current", ("cE", "cN"), ("m/s", "m/s")),
    ("log_scale", ("slog",), ("ppm",)),
    ("gravimeter_bias", ("bgrav",), ("mGal",)),
))
