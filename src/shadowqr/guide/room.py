"""How bright the room may be: the report's ``scan.room`` block and its words.

The simulator finds the brightest room light (a multiple of the paper's ambient, the lamp
unchanged) in which the code still reads (``Judge.room_scale``). What a person can use is a
ratio and a room: the room's light on the code against the lamp's, and, for a phone torch
held as the guide suggests, which everyday room is that bright. The figures are in
docs/method/room_light.md.
"""
from __future__ import annotations

__all__ = ["TORCH_LUX", "ROOMS", "room_block", "room_words"]

#: Illuminance of a phone's torch 150 mm from the code, on the code (lux): a 20-40 cd LED.
TORCH_LUX = 1000.0
#: Everyday rooms and their usual light on a table (lux), darkest first.
ROOMS = ((5.0, "a dark room"), (50.0, "a living room at night"),
         (150.0, "a lit living room or kitchen"), (500.0, "an office"),
         (1000.0, "a room by a window by day"))


def room_words(room_to_lamp: float) -> str:
    """The brightest room, in words, for a room-to-lamp light ratio."""
    if room_to_lamp <= 0.0:
        return "it does not read even in a dark room in the simulation: scan it in the dark"
    lux = room_to_lamp * TORCH_LUX
    fits = [name for level, name in ROOMS[1:] if level <= lux]
    room = f"{fits[-1]} or darker" if fits else ROOMS[0][1]
    return (f"the room's light on the code may be up to {100 * room_to_lamp:.0f} % of the "
            f"lamp's: with a phone torch 150 mm away (about {TORCH_LUX:.0f} lux), a room up to "
            f"about {lux:.0f} lux, {room}")


def room_block(light: dict) -> dict | None:
    """``scan.room`` from the report's ``light`` block (None when no room was predicted)."""
    scale = light.get("predicted_room_scale")
    if scale is None:
        return None
    ambient = float(light.get("ambient_lux") or 32.6)
    lamp = float(light.get("directional_lux") or 1227.6)
    # The paper measured its room (I_a) and its lamp (I_d) in lux on the code (§4.2).
    ratio = ambient * float(scale) / lamp
    return {"ambient_scale": float(scale), "room_to_lamp": round(ratio, 4),
            "room_lux_with_torch": round(ratio * TORCH_LUX, 1), "words": room_words(ratio)}
