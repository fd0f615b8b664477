"""Turns layer plans, in order, into G-code text and the motion table the print-time estimate plans.

The emitter is a builder local to one ``write_gcode`` call. Per layer, the extrusions are prepared
as arrays (``layer_paths``); a short pass over the plan's moves then decides travels, retractions,
role comments and feedrates, keeping the nozzle position and extruder state; finally the layer's text
is made by one ``%`` format over one template and all the layer's numbers, never a call per word.
The layers' motion rows are planned a block at a time as they come, so the estimate's arrays never
span the whole program.
"""

from __future__ import annotations

import math

import numpy as np

from pentaslice.dialects import Dialect
from pentaslice.geometry.types import FloatArray, IntArray
from pentaslice.kinematics import Cartesian
from pentaslice.stages.gcode.estimate import Motion, MotionPlanner
from pentaslice.stages.gcode.extrusion import slowed_speeds
from pentaslice.stages.gcode.fiveaxis import TableMove
from pentaslice.stages.gcode.layerpaths import LayerPaths, layer_paths
from pentaslice.toolpaths import LayerPlan, Role, Travel
from pentaslice_contracts.profiles import PrinterProfile
from pentaslice_contracts.settings import GcodeSettings

SAME_POINT_MM = 1e-6
"""A path that starts this close to the nozzle needs no travel to reach it."""
_ROW = 8  # motion row: end x, y, z, e, feed mm/s, arc turn, centre x, centre y
_PLAN_ROWS = 1 << 15
"""Motion rows planned together: enough to make numpy's per-call cost vanish, few enough to stay small."""


def _escape(line: str) -> str:
    return line.replace("%", "%%")


class Emitter:
    """Writes layers one after another; ``chunks`` is the text so far.

    Layers come in machine coordinates with the tool along +Z: ``volume`` is the machine's XYZ work
    volume. On a table machine, ``layer`` also writes the table move due before the layer;
    ``rotary_feed`` is the F word of table moves (degrees/min).
    """

    def __init__(
        self,
        settings: GcodeSettings,
        profile: PrinterProfile,
        dialect: Dialect,
        volume: Cartesian,
        layer_count: int,
        rotary_feed: int = 0,
    ) -> None:
        self.settings = settings
        self.profile = profile
        self.dialect = dialect
        self.volume = volume
        self.rotary_f = rotary_feed
        self.arcs = settings.arc_fitting and dialect.supports_arcs
        self.chunks: list[str] = []
        # Motion rows not planned yet, by layer, and the planned time so far (total and per layer).
        self.tables: list[FloatArray] = []
        self.table_layers: list[int] = []
        self.table_rows = 0
        self.last_end: FloatArray | None = None
        self.planner = MotionPlanner(profile.limits)
        self.print_time_s = 0.0
        self.layer_times_s = np.zeros(layer_count)
        self.pos: tuple[float, float, float] | None = None
        self.e_abs = 0.0
        self.feed = -1
        self.retracted = False
        self.role: Role | None = None
        self.extruded_mm = 0.0
        self.arcs_written = 0
        # Per-layer buffers: template parts and single motion rows with their place in the layer.
        self.parts: list[str] = []
        self.singles: list[tuple[float, ...]] = []
        self.single_at: list[int] = []
        self.seq = 0
        c = f"%.{settings.decimal_places}f"
        self.c = c
        self.travel_f = round(settings.travel_speed_mm_s * 60.0)
        self.z_f = round(min(settings.travel_speed_mm_s, profile.limits.max_speed_z_mm_s) * 60.0)
        self.retract_f = round(settings.retract_speed_mm_s * 60.0)
        self.line_tpl = f"G1 X{c} Y{c} E%.5f\n"
        arc_tpl = f"G3 X{c} Y{c} I{c} J{c} E%.5f\n"
        self.templates = np.array([arc_tpl.replace("G3", "G2", 1), self.line_tpl, arc_tpl])  # by turn + 1
        self.line_z_tpl = f"G1 X{c} Y{c} Z{c} E%.5f\n"

    # -- single moves --------------------------------------------------------------------------
    def _feed_word(self, f: int) -> str:
        if f == self.feed:
            return ""
        self.feed = f
        return f" F{f}"

    def _single(self, text: str, end: tuple[float, float, float], e: float, feed: int) -> None:
        self.parts.append(text)
        self.single_at.append(self.seq)
        self.singles.append((*end, e, feed / 60.0, 0.0, math.nan, math.nan))
        self.seq += 1
        self.pos = end

    def _z_move(self, z: float) -> None:
        assert self.pos is not None
        self._single(f"G0 Z{self.c % z}{self._feed_word(self.z_f)}\n", (self.pos[0], self.pos[1], z), 0.0, self.z_f)

    def _xy_move(self, x: float, y: float) -> None:
        assert self.pos is not None
        text = f"G0 X{self.c % x} Y{self.c % y}{self._feed_word(self.travel_f)}\n"
        self._single(text, (x, y, self.pos[2]), 0.0, self.travel_f)

    def _filament_move(self, e: float) -> None:
        assert self.pos is not None
        if self.settings.relative_e:
            word = f"E{e:.5f}"
        else:
            self.e_abs += e
            word = f"E{self.e_abs:.5f}"
        self._single(f"G1 {word}{self._feed_word(self.retract_f)}\n", self.pos, e, self.retract_f)

    def travel(self, to: tuple[float, float, float], retract: bool, hop_mm: float) -> None:
        """Move without extruding; retract first when asked, lift by ``hop_mm`` while crossing."""
        x, y, z = to
        if self.pos is None:
            # Where the start template left the nozzle is unknown: lower to the layer, then go there.
            # The estimate starts timing at that point.
            self.parts.append(f"G0 Z{self.c % z}{self._feed_word(self.z_f)}\n")
            self.pos = to
            self._xy_move(x, y)
            return
        px, py, pz = self.pos
        moves_xy = abs(x - px) > SAME_POINT_MM or abs(y - py) > SAME_POINT_MM
        if not moves_xy and abs(z - pz) <= SAME_POINT_MM:
            return
        length = self.settings.retract_length_mm
        if retract and moves_xy and not self.retracted and length > 0.0:
            self._filament_move(-length)
            self.retracted = True
        if hop_mm > 0.0 and moves_xy:
            self._z_move(max(pz, z) + hop_mm)
        elif z > pz + SAME_POINT_MM:
            self._z_move(z)
        if moves_xy:
            self._xy_move(x, y)
        if abs(self.pos[2] - z) > SAME_POINT_MM:
            self._z_move(z)

    # -- extrusions ----------------------------------------------------------------------------
    def _begin_path(self, lp: LayerPaths, k: int, feed: int) -> None:
        """Reach path ``k``'s start, prime if retracted, say its role and set its feedrate."""
        first = (float(lp.first[k, 0]), float(lp.first[k, 1]), float(lp.first[k, 2]))
        pos = self.pos
        if pos is None or max(abs(first[0] - pos[0]), abs(first[1] - pos[1]), abs(first[2] - pos[2])) > SAME_POINT_MM:
            self.travel(first, retract=False, hop_mm=0.0)
        if self.retracted:
            self._filament_move(self.settings.retract_length_mm)
            self.retracted = False
        role = lp.roles[k]
        if role is not self.role:
            self.role = role
            self.parts.append(f";TYPE:{role.value}\n")
        if feed != self.feed:
            self.feed = feed
            self.parts.append(f"G1 F{feed}\n")

    def _path_template(self, lp: LayerPaths, k: int) -> str:
        rows = slice(int(lp.row_start[k]), int(lp.row_start[k + 1]))
        count = rows.stop - rows.start
        if lp.has_arc[k]:
            return "".join(self.templates[lp.turn[rows] + 1].tolist())
        return (self.line_tpl if lp.flat[k] else self.line_z_tpl) * count

    def _speeds(self, plan: LayerPlan, lp: LayerPaths) -> FloatArray:
        """Speed of each path after the minimum-layer-time slowdown (travel and retractions keep theirs)."""
        s = self.settings
        if s.min_layer_time_s <= 0.0 or len(lp.roles) == 0:
            return lp.speed_mm_s
        starts, ends, retracts = [], [], 0
        for i, move in enumerate(plan.moves):
            if isinstance(move, Travel):
                starts.append(move.to)
                ends.append(move.to)
                retracts += move.retract
            elif lp.move_path[i] >= 0:
                starts.append(lp.first[lp.move_path[i]])
                ends.append(lp.last[lp.move_path[i]])
        begin = np.asarray([self.pos if self.pos is not None else starts[0], *ends[:-1]], dtype=np.float64)
        gaps = float(np.linalg.norm(np.asarray(starts, dtype=np.float64) - begin, axis=1).sum())
        other = gaps / s.travel_speed_mm_s + retracts * 2.0 * s.retract_length_mm / s.retract_speed_mm_s
        return slowed_speeds(lp.length_mm, lp.speed_mm_s, other, s)

    # -- layers --------------------------------------------------------------------------------
    def layer(self, plan: LayerPlan, index: int, table: TableMove | None = None) -> None:
        """Write layer ``index`` (0-based position in the program) with its comments and state changes,
        after the table move ``table`` when one is due."""
        lp = layer_paths(plan, index, self.settings, self.profile, self.arcs)
        self._check_reach(plan, lp)
        self.parts, self.singles, self.single_at, self.seq = [], [], [], 0
        z_text = f"{plan.z_mm:.{self.settings.decimal_places}f}"
        self.parts.append(f";LAYER:{index}\n;Z:{z_text}\n;HEIGHT:{plan.height_mm:g}\n")
        lines = [*self.dialect.layer_change(index, plan.z_mm), *self._state_changes(index)]
        if not self.settings.relative_e:
            lines.append(self.dialect.reset_extruder())
            self.e_abs = 0.0
        self.parts.extend(_escape(line) + "\n" for line in lines)
        if table is not None:
            self._turn_table(table, plan)
        feeds = np.round(self._speeds(plan, lp) * 60.0).astype(np.int64)
        feed_list = feeds.tolist()
        self.role = None
        path_at = np.zeros(len(lp.roles), dtype=np.int64)
        e_start = np.zeros(len(lp.roles))
        for i, move in enumerate(plan.moves):
            if isinstance(move, Travel):
                self.travel((float(move.to[0]), float(move.to[1]), float(move.to[2])), move.retract, move.z_hop_mm)
                continue
            k = int(lp.move_path[i])
            if k < 0:
                continue
            self._begin_path(lp, k, feed_list[k])
            self.parts.append(self._path_template(lp, k))
            path_at[k] = self.seq
            self.seq += int(lp.row_start[k + 1] - lp.row_start[k])
            e_start[k] = self.e_abs
            self.e_abs += float(lp.e_mm[k])
            last = lp.last[k]
            self.pos = (float(last[0]), float(last[1]), float(last[2]))
        self.chunks.append("".join(self.parts) % tuple(self._values(lp, e_start).tolist()))
        self.tables.append(self._table(lp, path_at, feeds))
        self.table_layers.append(index)
        self.table_rows += self.seq
        if self.table_rows >= _PLAN_ROWS:
            self._plan_tables()
        self.extruded_mm += float(lp.e_mm.sum())
        self.arcs_written += int(np.count_nonzero(lp.turn))

    def _check_reach(self, plan: LayerPlan, lp: LayerPaths) -> None:
        stops = [(*move.to[:2], move.to[2] + move.z_hop_mm) for move in plan.moves if isinstance(move, Travel)]
        points = np.concatenate([lp.points, np.asarray(stops, dtype=np.float64).reshape(-1, 3)])
        axes = np.concatenate([lp.tool_axis, np.tile([0.0, 0.0, 1.0], (len(stops), 1))])
        self.volume.check_limits(self.volume.to_machine(points, axes))

    def _turn_table(self, move: TableMove, plan: LayerPlan) -> None:
        """Retract, lift to the safe height, turn the table, then go above the layer's first point and down.

        Where the start template left the nozzle is unknown: the first lift is not timed. A first
        component in the homed pose (A = C = 0) needs no lift: the table is flat, as on a 3-axis printer.
        """
        c = self.c
        self.parts.append(f";COMPONENT:{move.component} A={move.a_deg:.3f} C={move.c_deg:.3f}\n")
        if self.pos is None and move.a_deg == 0.0 and move.c_deg == 0.0:
            self.parts.append(f"G0 A{move.a_deg:.3f} C{move.c_deg:.3f}{self._feed_word(self.rotary_f)}\n")
            return
        if self.pos is None:
            self.parts.append(f"G0 Z{c % move.safe_z_mm}{self._feed_word(self.z_f)}\n")
        else:
            if not self.retracted and self.settings.retract_length_mm > 0.0:
                self._filament_move(-self.settings.retract_length_mm)
                self.retracted = True
            self._z_move(move.safe_z_mm)
        self.parts.append(f"G0 A{move.a_deg:.3f} C{move.c_deg:.3f}{self._feed_word(self.rotary_f)}\n")
        self.print_time_s += move.time_s
        self.layer_times_s[move.layer] += move.time_s
        first = next((m.to if isinstance(m, Travel) else m.points[0] for m in plan.moves), None)
        if first is None:
            return
        x, y, z = float(first[0]), float(first[1]), float(first[2])
        if self.pos is None:
            self.pos = (x, y, move.safe_z_mm)
        self._xy_move(x, y)
        self._z_move(z)

    def _values(self, lp: LayerPaths, e_start: FloatArray) -> FloatArray:
        """Every number of the layer's extrusion lines, in the order the templates ask for them."""
        rows = len(lp.e)
        row_path = np.repeat(np.arange(len(lp.roles)), np.diff(lp.row_start))
        e_col = lp.e
        if not self.settings.relative_e:
            cum = np.cumsum(lp.e)
            before = cum[lp.row_start[:-1]] - lp.e[lp.row_start[:-1]]
            e_col = e_start[row_path] + cum - before[row_path]
        # I and J are taken from the start as written, so the firmware's centre is the fitted one.
        scale = 10.0**self.settings.decimal_places
        ij = lp.centre - np.round(lp.start[:, :2] * scale) / scale
        table = np.column_stack([lp.end, ij, e_col])
        arc = lp.turn != 0
        mask = np.ones((rows, 6), dtype=bool)
        mask[:, 2] = ~lp.flat[row_path]
        mask[~arc, 3:5] = False
        values: FloatArray = table[mask]
        return values

    def _table(self, lp: LayerPaths, path_at: np.ndarray, feeds: np.ndarray) -> FloatArray:
        """The layer's motion rows in execution order: singles and path moves interleaved."""
        table = np.empty((self.seq, _ROW))
        if self.singles:
            table[np.asarray(self.single_at)] = np.asarray(self.singles)
        row_path = np.repeat(np.arange(len(lp.roles)), np.diff(lp.row_start))
        at = path_at[row_path] + np.arange(len(lp.e)) - lp.row_start[:-1][row_path]
        table[at] = np.column_stack([lp.end, lp.e, feeds[row_path] / 60.0, lp.turn, lp.centre])
        return table

    def _state_changes(self, index: int) -> list[str]:
        """Temperature and fan commands due at the start of layer ``index``."""
        s, d = self.settings, self.dialect
        lines = []
        if index == 1 and s.nozzle_temp_c != s.first_layer_nozzle_temp_c:
            lines.append(d.set_temperature(0, s.nozzle_temp_c, wait=False))
        if index == 1 and s.bed_temp_c != s.first_layer_bed_temp_c:
            lines.append(d.set_bed_temperature(s.bed_temp_c, wait=False))
        if index == s.fan_start_layer - 1:
            lines.append(d.fan(s.fan_ratio))
        elif index == 0:
            lines.append(d.fan(0.0))
        return lines

    def planned_times_s(self) -> tuple[float, FloatArray]:
        """Planned print time of all moves written (s) and per layer ((layer_count,) s); call once, at the end."""
        self._plan_tables()
        self._tally(*self.planner.finish())
        return self.print_time_s, self.layer_times_s

    def _plan_tables(self) -> None:
        if self.table_rows:
            table = np.concatenate(self.tables)
            counts = [len(t) for t in self.tables]
            end = table[:, :3]
            # The very first move starts where it ends: the estimate starts timing there.
            before = end[:1] if self.last_end is None else self.last_end[None]
            motion = Motion(
                start=np.concatenate([before, end[:-1]]),
                end=end,
                e=table[:, 3],
                feed_mm_s=table[:, 4],
                arc=table[:, 5].astype(np.int64),
                centre=table[:, 6:8],
                layer=np.repeat(np.asarray(self.table_layers, dtype=np.int64), counts),
            )
            self.last_end = end[-1].copy()
            self._tally(*self.planner.push(motion))
        self.tables, self.table_layers, self.table_rows = [], [], 0

    def _tally(self, times_s: FloatArray, layers: IntArray) -> None:
        self.print_time_s += float(times_s.sum())
        inside = (layers >= 0) & (layers < len(self.layer_times_s))
        self.layer_times_s += np.bincount(layers[inside], weights=times_s[inside], minlength=len(self.layer_times_s))
