"""Walk a recipe's steps in order, tracking what the gimbal and the unit have done, and emit plan steps:
the manual's order of the calibration commands, the cable wrap along the commanded path, turns that are rolls
and pitches, verification before save."""

from __future__ import annotations

from station.engine.plan import (
    MODEL_SETTLE_FALLBACK_S,
    Calibrate,
    Checkpoint,
    Move,
    ReadBack,
    Save,
    Settle,
    Step,
    Turn,
    VerifyPose,
    VerifyTurn,
)
from station.motion_limits import DEFAULT_GIMBAL_LIMITS
from station.protocol.messages import FACES

from . import schema as s
from .errors import RecipeError
from .poses import FACE_POSES, face_at, is_roll_axis

# The manual's order of the one calibration command (sections 5.5.1-5.5.4).
MANUAL_ORDER: tuple[str, ...] = (
    ("gyro-bias", "gyro-scale-start", "turn-x", "turn-y") + ("face-pass1",) * 6 + ("face-pass2",) * 6
)


class Sequencer:
    def __init__(self, file: str, rf: s.RecipeFile) -> None:
        self.file, self.m = file, rf.motion
        self.out: list[Step] = []
        self.warnings: list[str] = []
        self.pos: list[float] | None = None  # commanded (outer, inner); unknown until the first move
        self.cal = 0  # how many calibrate steps of MANUAL_ORDER are done
        self.seen: set[str] = set()  # faces done in the current pass
        self.turns_since_cal: list[tuple[int, Turn]] = []
        self.last: Step | None = None  # the last non-settle plan step
        self.verify_names: dict[str, int] = {}
        self.save_at: int | None = None
        self.read_back_at: int | None = None

    def fail(self, i: int, field: str, problem: str) -> RecipeError:
        return RecipeError(self.file, f"steps[{i}].{field}", problem)

    @property
    def integrating(self) -> bool:
        """Between the scale start and the turn-y capture the unit integrates every rotation it sees."""
        return 2 <= self.cal < 4

    def emit(self, step: Step) -> None:
        self.out.append(step)
        if not isinstance(step, Settle):
            self.last = step

    # --- steps -----------------------------------------------------------------------------------------

    def step(self, i: int, st: s.AnyStep) -> None:
        if self.save_at is not None and isinstance(st, s.CalibrateStep | s.VerifyPoseStep | s.VerifyTurnStep):
            raise self.fail(
                i,
                "kind",
                f"{st.kind} after save (steps[{self.save_at}]): save must come after "
                "every calibrate and verify step, so only a verified calibration is stored",
            )
        handler = getattr(self, f"_{st.kind}")
        handler(i, st)

    def _move(self, i: int, st: s.MoveStep) -> None:
        self.go(i, st, [st.outer, st.inner], st.label or f"move to ({st.outer:g}, {st.inner:g})", force=True)

    def _turn(self, i: int, st: s.TurnStep) -> None:
        if self.pos is None:
            raise self.fail(
                i,
                "kind",
                "a turn is relative and the gimbal's position is not known yet: "
                "put a move (or a calibrate with a pose or face) before it",
            )
        k = 0 if st.axis == "x" else 1
        if st.axis == "x" and not is_roll_axis(self.pos[1]):
            raise self.fail(
                i,
                "axis",
                f"an x turn needs the inner axis at 0 or 180° to be a roll about the "
                f"sensor's x; inner is at {self.pos[1]:g}°",
            )
        end = self.pos[k] + st.degrees
        if abs(end) > DEFAULT_GIMBAL_LIMITS.travel:
            name = "outer" if k == 0 else "inner"
            raise self.fail(
                i,
                "degrees",
                f"turns {name} from {self.pos[k]:g}° to {end:g}°, beyond "
                f"±{DEFAULT_GIMBAL_LIMITS.travel:g}° (cable wrap); turn the other way or move back first",
            )
        if self.integrating:
            want = MANUAL_ORDER[self.cal][-1]
            if self.turns_since_cal:
                raise self.fail(
                    i, "kind", f"a second turn before the turn-{want} capture would be integrated into it"
                )
            if st.axis != want or abs(st.degrees) != 360:
                raise self.fail(
                    i,
                    "axis" if st.axis != want else "degrees",
                    f"the manual's next step is a full 360° turn about {want}, got {st.degrees:g}° "
                    f"about {st.axis}",
                )
        v, a = st.velocity or self.m.turn_velocity, st.accel or self.m.turn_accel or self.m.accel
        self.warn_fast(i, v, a)
        turn = Turn(st.axis, st.degrees, v, a, st.label or f"turn {st.axis} {st.degrees:+g}°")
        self.emit(turn)
        self.turns_since_cal.append((i, turn))
        self.pos[k] = end
        self.settle_after(st.settle, a, (k == 0, k == 1))

    def _settle(self, i: int, st: s.SettleStep) -> None:
        self.emit(Settle(st.seconds, st.label or f"settle {st.seconds:g} s"))

    def _calibrate(self, i: int, st: s.CalibrateStep) -> None:
        if self.cal >= len(MANUAL_ORDER):
            raise self.fail(i, "phase", "the calibration is already complete (16 commands)")
        want = MANUAL_ORDER[self.cal]
        if st.phase != want:
            after = f"after {MANUAL_ORDER[self.cal - 1]}" if self.cal else "first"
            raise self.fail(
                i, "phase", f"out of the manual's order: expected {want} ({after}), got {st.phase}"
            )
        target = self.target(i, st.face, st.pose)
        if want in ("turn-x", "turn-y"):
            if target is not None:
                raise self.fail(
                    i,
                    "pose" if st.pose else "face",
                    f"{want} captures where the turn ended; a move here would be integrated into the turn",
                )
            if not self.turns_since_cal or self.last is not self.turns_since_cal[-1][1]:
                raise self.fail(i, "phase", f"{want} must directly follow its 360° turn (settles allowed)")
        elif target is not None:
            self.go(i, st, target, f"to {face_at(*target) or self.fmt(target)} for {st.phase}")
        if self.pos is None:
            raise self.fail(i, "pose", "the gimbal's position is not known yet: give a pose or face")
        face = face_at(*self.pos)
        if want in ("gyro-bias", "gyro-scale-start") and face != "+z":
            raise self.fail(
                i,
                "pose",
                f"{want} must be level (+z up); the gimbal is at {self.where()}, {face or 'no face'} up",
            )
        if want.startswith("face-pass"):
            if face is None:
                raise self.fail(i, "pose", f"the gimbal is at {self.where()}: no face is up (±5°)")
            if face in self.seen:
                raise self.fail(i, "face", f"face {face} is already done in {want}")
            self.seen.add(face)
            if len(self.seen) == len(FACES):
                self.seen = set()
        is_face = want.startswith("face") or want.startswith("gyro")
        self.emit(
            Calibrate(
                want,
                face if is_face else None,
                st.label or f"calibrate {want}" + (f" {face}" if is_face else ""),
            )
        )
        self.cal += 1
        self.turns_since_cal = []

    def _verify_pose(self, i: int, st: s.VerifyPoseStep) -> None:
        self.before_verify(i, st.name)
        self.go(i, st, list(st.pose), f"to ({st.pose[0]:g}, {st.pose[1]:g}) for verify {st.name}")
        self.emit(VerifyPose(st.name, st.pose[0], st.pose[1], st.seconds, st.label or f"verify {st.name}"))

    def _verify_turn(self, i: int, st: s.VerifyTurnStep) -> None:
        self.before_verify(i, st.name)
        if not isinstance(self.last, Turn):
            raise self.fail(i, "kind", "verify_turn must directly follow a turn (settles allowed)")
        t = self.last
        self.emit(
            VerifyTurn(st.name, t.axis, t.degrees, st.label or f"verify {st.name} ({t.axis} {t.degrees:+g}°)")
        )

    def _save(self, i: int, st: s.SaveStep) -> None:
        if self.cal < len(MANUAL_ORDER):
            raise self.fail(
                i,
                "kind",
                f"save before the calibration is complete ({self.cal} of "
                f"{len(MANUAL_ORDER)} calibrate steps done): the unit refuses a half-done one",
            )
        self.save_at = i
        self.emit(Save(st.label or "save"))

    def _read_back(self, i: int, st: s.ReadBackStep) -> None:
        if self.save_at is None or self.read_back_at is not None:
            raise self.fail(i, "kind", "read_back must come once, after save")
        self.read_back_at = i
        self.emit(ReadBack(st.label or "read back"))

    def _checkpoint(self, i: int, st: s.CheckpointStep) -> None:
        if self.integrating:
            raise self.fail(
                i,
                "kind",
                "no checkpoint between gyro-scale-start and turn-y: a pause would "
                "integrate the gyro's residual bias into the turn",
            )
        self.emit(Checkpoint(st.label or "checkpoint"))

    # --- helpers ---------------------------------------------------------------------------------------

    def target(self, i: int, face: str | None, pose: list[float] | None) -> list[float] | None:
        if pose is not None:
            if face is not None and face_at(*pose) != face:
                raise self.fail(
                    i, "pose", f"{self.fmt(pose)} puts {face_at(*pose) or 'no face'} up, not {face}"
                )
            return list(pose)
        return list(FACE_POSES[face]) if face is not None else None

    def go(self, i: int, st: s.Motion, target: list[float], label: str, force: bool = False) -> None:
        """Move and settle, unless the gimbal is already commanded there (a move step always moves)."""
        if self.pos == target and not force:
            return
        if self.integrating:
            raise self.fail(
                i,
                "kind",
                "a move between gyro-scale-start and turn-y would be integrated into "
                "the turn; only the two 360° turns may move the unit there",
            )
        v, a = st.velocity or self.m.velocity, st.accel or self.m.accel
        self.warn_fast(i, v, a)
        self.emit(Move(target[0], target[1], v, a, label))
        moved = (True, True) if self.pos is None else (self.pos[0] != target[0], self.pos[1] != target[1])
        self.pos = list(target)
        self.settle_after(st.settle, a, moved)

    def warn_fast(self, i: int, v: float, a: float) -> None:
        lim = DEFAULT_GIMBAL_LIMITS.outer
        if v > lim.max_velocity or a > lim.max_accel:
            self.warnings.append(
                f"steps[{i}]: {v:g} °/s, {a:g} °/s² exceed the gimbal's "
                f"{lim.max_velocity:g} °/s, {lim.max_accel:g} °/s²; the drive clamps them"
            )

    def settle_after(self, override: float | None, accel: float, moved: tuple[bool, bool]) -> None:
        """The settle after a motion: the step's own or [motion]'s seconds, or with `settle = "model"` the
        fixture model's for this motion's deceleration (the drive's: the commanded one within its maximum)."""
        seconds = self.m.settle if override is None else override
        if isinstance(seconds, str):  # "model" (only [motion] may say so: a step's own settle is seconds)
            # the engine commands decel = accel; each drive brakes at that within its maximum
            g = DEFAULT_GIMBAL_LIMITS
            decel = (min(accel, g.outer.max_decel) if moved[0] else 0.0,
                     min(accel, g.inner.max_decel) if moved[1] else 0.0)
            self.emit(Settle(MODEL_SETTLE_FALLBACK_S, f"settle (fixture model; {MODEL_SETTLE_FALLBACK_S:g} s "
                             "without one)", decel=decel))
            return
        if seconds > 0:
            self.emit(Settle(seconds, f"settle {seconds:g} s"))

    def before_verify(self, i: int, name: str) -> None:
        if 0 < self.cal < len(MANUAL_ORDER):
            raise self.fail(i, "kind", "verification before the calibration is complete")
        if name in self.verify_names:
            raise self.fail(i, "name", f"{name!r} is already used by steps[{self.verify_names[name]}]")
        self.verify_names[name] = i

    def where(self) -> str:
        return self.fmt(self.pos) if self.pos else "an unknown pose"

    @staticmethod
    def fmt(pose: list[float]) -> str:
        return f"({pose[0]:g}, {pose[1]:g})"

    def finish(self) -> None:
        n = len(MANUAL_ORDER)
        if 0 < self.cal < n:
            raise RecipeError(
                self.file,
                "steps",
                f"the calibration stops after {self.cal} of {n} calibrate "
                f"steps; the manual's next one is {MANUAL_ORDER[self.cal]}",
            )
        if self.cal == n and self.save_at is None:
            self.warnings.append("steps: the calibration is never saved")
        if self.save_at is not None and self.read_back_at is None:
            self.warnings.append("steps: save is not followed by read_back")
