"""Golden frames: the wire bytes the codec must emit for fixed messages, the same vectors as in
docs/protocol.md. The hex is frozen here on purpose: a codec change that alters the wire fails the tests.
The doc's dumps are printed by `python -m tests.protocol.gen_golden`, which also checks them against
this file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from station.protocol.messages import (
    UNLOCK_KEY,
    CalData,
    CalResult,
    CalResultEvent,
    CalState,
    Cmd,
    Content,
    Event,
    Identity,
    Led,
    Nak,
    NakInfo,
    Resp,
    Status,
    StatusFlag,
    StreamStart,
    pack_u32,
)
from station.protocol.samples import SampleBlock, sample_dtype


@dataclass(frozen=True)
class Golden:
    name: str
    title: str  # as the doc heads the dump
    ftype: int
    seq: int
    message: object  # a payload dataclass, or raw bytes for ACK/GET_CAL/UNLOCK/empty payloads
    hex: str

    @property
    def payload(self) -> bytes:
        return self.message if isinstance(self.message, bytes) else self.message.pack()

    @property
    def wire(self) -> bytes:
        return bytes.fromhex(self.hex)


def _records(content: int, rows: list[dict]) -> np.ndarray:
    rec = np.zeros(len(rows), dtype=sample_dtype(content))
    for i, row in enumerate(rows):
        for k, v in row.items():
            rec[k][i] = v
    return rec


# Values are exact in float32 so that decoding gives back equal objects.
_ALL = int(Content.RAW | Content.CAL | Content.EULER)
SAMPLES_ALL = SampleBlock(1000, 1, _ALL, _records(_ALL, [
    dict(ax_raw=12, ay_raw=-40, az_raw=-8192, gx_raw=3, gy_raw=-2, temp_raw=2512,
         ax=0.0, ay=-0.0048828125, az=-1.0, gx=0.015625, gy=-0.0078125, roll=0.125, pitch=-0.25),
    dict(ax_raw=10, ay_raw=-41, az_raw=-8190, gx_raw=4, gy_raw=-1, temp_raw=2512,
         ax=-0.000244140625, ay=-0.0048828125, az=-0.999755859375, gx=0.0234375, gy=-0.00390625,
         roll=0.125, pitch=-0.25),
]))
SAMPLES_RAW = SampleBlock(2005, 5, int(Content.RAW), _records(int(Content.RAW), [
    dict(ax_raw=0, ay_raw=0, az_raw=-8192, gx_raw=0, gy_raw=0, temp_raw=2600),
    dict(ax_raw=1, ay_raw=-1, az_raw=-8191, gx_raw=2, gy_raw=-3, temp_raw=2601),
]))
IDENTITY = Identity("NTA0010001", "NT-ARS", 1, 4, 0, int(CalState.GYRO_BIAS), int(StatusFlag.NVM_VALID))
STATUS = Status(cal_state=int(CalState.GYRO_SCALE_START), led=int(Led.SLOW_BLINK),
                last_result=int(CalResult.OK), last_state=int(CalState.GYRO_BIAS),
                flags=int(StatusFlag.NVM_VALID | StatusFlag.RAM_DIRTY),
                temp_centi_c=2512, tick=1500, faces_pass1=0, faces_pass2=0, turns=0)
CAL_DATA = CalData(1, {
    "gyro_bias": (0.5, -0.25), "gyro_scale": (1.0, 1.0), "accel_bias": (0.0, 0.0, 0.0),
    "accel_scale": (1.0, 1.0, 1.0), "accel_matrix": (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
    "accel_tempco": (0.000244140625, -0.00048828125, 0.0001220703125),
    "gyro_tempco": (0.0078125, -0.00390625),
})

VECTORS: list[Golden] = [
    Golden("identify", "IDENTIFY request, seq 1", Cmd.IDENTIFY, 1, b"",
           "a55a00000101d0a7"),
    Golden("identity", "IDENTITY answer to seq 1", Resp.IDENTITY, 1, IDENTITY,
           "a55a1e0081014e5441303031303030310000000000004e542d4152530000010400000400669e"),
    Golden("status_req", "STATUS request, seq 2", Cmd.STATUS, 2, b"",
           "a55a00000502775b"),
    Golden("status", "STATUS answer to seq 2", Resp.STATUS, 2, STATUS,
           "a55a0f008502010300002400d009dc050000000000b198"),
    Golden("stream_start", "STREAM_START 500 Hz, RAW|CAL|EULER, seq 3", Cmd.STREAM_START, 3,
           StreamStart(500, _ALL),
           "a55a03000203f40107578a"),
    Golden("ack_stream_start", "ACK to STREAM_START seq 3", Resp.ACK, 3, bytes([Cmd.STREAM_START]),
           "a55a010080030216f5"),
    Golden("calibrate", "CALIBRATE request, seq 4", Cmd.CALIBRATE, 4, b"",
           "a55a000004048008"),
    Golden("ack_calibrate", "ACK to CALIBRATE seq 4", Resp.ACK, 4, bytes([Cmd.CALIBRATE]),
           "a55a0100800404470c"),
    Golden("cal_result", "CAL_RESULT event: gyro bias step OK, face +z, capture from tick 1501",
           Event.CAL_RESULT, 0,
           CalResultEvent(int(CalState.GYRO_BIAS), int(CalResult.OK), 0, first_tick=1501, count=1000),
           "a55a0900c100000000dd050000e803db13"),
    Golden("nak_locked", "NAK to SET_CAL seq 5: LOCKED", Resp.NAK, 5,
           NakInfo(int(Cmd.SET_CAL), int(Nak.LOCKED)),
           "a55a0200ff050702d69c"),
    Golden("nak_unknown", "NAK to an unknown command 0x42 seq 6: UNKNOWN_COMMAND", Resp.NAK, 6,
           NakInfo(0x42, int(Nak.UNKNOWN_COMMAND)),
           "a55a0200ff0642055847"),
    Golden("get_cal", "GET_CAL stored (NVM) set, seq 7", Cmd.GET_CAL, 7, bytes([1]),
           "a55a01000607014b80"),
    Golden("cal_data", "CAL_DATA answer to seq 7", Resp.CAL_DATA, 7, CAL_DATA,
           ("a55a61008607010000003f000080be0000803f0000803f000000000000000000"
            "0000000000803f0000803f0000803f0000803f00000000000000000000000000"
            "00803f0000000000000000000000000000803f00008039000000ba0000003900"
            "00003c000080bb64d6")),
    Golden("unlock", "UNLOCK with the factory key, seq 8", Cmd.UNLOCK, 8, pack_u32(UNLOCK_KEY),
           "a55a04000b085241544e6326"),
    Golden("reboot", "REBOOT request, seq 9", Cmd.REBOOT, 9, b"",
           "a55a00000a0922fa"),
    Golden("boot", "BOOT event", Event.BOOT, 0, IDENTITY,
           "a55a1e00c2004e5441303031303030310000000000004e542d4152530000010400000400f2d8"),
    Golden("samples_all", "SAMPLES: 2 records, RAW|CAL|EULER, first tick 1000, step 1", Event.SAMPLES, 0,
           SAMPLES_ALL,
           ("a55a5700c000e80300000102070c00d8ff00e00300feffd009000000000000a0"
            "bb000080bf0000803c000000bc0000003e000080be0a00d7ff02e00400ffffd0"
            "09000080b90000a0bb00f07fbf0000c03c000080bb0000003e000080be9a00")),
    Golden("samples_raw", "SAMPLES: 2 records, RAW only (100 Hz), first tick 2005, step 5", Event.SAMPLES, 0,
           SAMPLES_RAW,
           "a55a1f00c000d50700000502010000000000e000000000280a0100ffff01e00200fdff290ae9b5"),
]
BY_NAME = {g.name: g for g in VECTORS}
