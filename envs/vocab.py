"""The closed vocabulary of the simulated world: landmark categories, colours,
relations, and the physical size of each category. (The families are the
registered ones: envs.families.FAMILIES.)"""
from __future__ import annotations

CATEGORIES = ("car", "truck", "bus", "van", "pedestrian", "cyclist", "cone")
VEHICLE_CATEGORIES = ("car", "truck", "bus", "van")
COLORS = ("red", "blue", "white", "black", "silver", "yellow", "green")
RELATIONS = ("behind", "in_front_of", "left_of", "right_of", "next_to")
SIDES = ("left", "right")
PLACES = ("lane", "curb", "sidewalk")  # where a curbside landmark stands

# RGB of each colour name (what the renderer paints and the instruction names).
COLOR_RGB: dict[str, tuple[int, int, int]] = {
    "red": (200, 30, 30),
    "blue": (30, 70, 200),
    "white": (235, 235, 235),
    "black": (25, 25, 28),
    "silver": (160, 165, 172),
    "yellow": (235, 200, 30),
    "green": (30, 150, 60),
}

# Footprint length x width and height in metres.
CATEGORY_SIZE: dict[str, tuple[float, float, float]] = {
    "car": (4.5, 1.9, 1.5),
    "van": (5.2, 2.0, 2.2),
    "truck": (8.0, 2.5, 3.4),
    "bus": (11.0, 2.6, 3.2),
    "pedestrian": (0.5, 0.6, 1.75),
    "cyclist": (1.8, 0.6, 1.7),
    "cone": (0.45, 0.45, 0.75),
}

# Categories that carry a colour (people wear it on the torso, cones are
# traffic-orange unless a colour is given).
DEFAULT_PLACE = {
    "car": "lane", "van": "lane", "truck": "lane", "bus": "lane",
    "cone": "lane", "cyclist": "curb", "pedestrian": "sidewalk",
}

EGO_LENGTH = 5.0  # highway-env Vehicle.LENGTH
REGION_LENGTH_M = 6.0
REGION_GAP_M = EGO_LENGTH / 2 + 0.5  # docs/scenarios.md: stopping in a region is not a collision
