"""Lab object models: weighted attribute sets per class, skewed the way real offices are.

Most chairs really are the same black mesh office chair and most monitors the same black Dell; the
rare variants (an orange seat cushion, a monitor with sticky notes, a yellow JUSTRITE cabinet) and
readable text (room signs, name cards, whiteboard notes, banners) are what can tell places apart.
Each model is ``(weight, attributes)``; attributes hold ``noun``, ``colour``, ``material``,
``features`` (phrases said after "with"), optional ``text``, ``text_scale`` (how large the print is)
and ``state``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "MODELS",
    "draw_attributes",
    "canonical_description",
    "PERSON_NAMES",
    "WHITEBOARD_NOTES",
    "BANNER_TEXTS",
    "DYNAMIC_MODELS",
    "HALLUCINATIONS",
    "NOUN_SYNONYMS",
    "COLOUR_SYNONYMS",
    "COLOUR_CONFUSIONS",
    "MATERIAL_SYNONYMS",
    "CLASS_CONFUSIONS",
    "MONITOR_STATES",
]

Model = tuple[float, dict[str, Any]]

MONITOR_STATES = (
    "screen off",
    "showing code",
    "showing a terminal",
    "showing RViz",
    "showing a spreadsheet",
    "showing a desktop wallpaper",
    "showing a video call",
    "showing a plot",
)

MODELS: dict[str, list[Model]] = {
    "chair": [
        (0.55, {"noun": "office chair", "colour": "black", "material": "mesh", "features": ["wheels", "armrests"]}),
        (
            0.12,
            {
                "noun": "office chair",
                "colour": "black",
                "material": "mesh",
                "features": ["orange seat cushion", "wheels"],
            },
        ),
        (0.10, {"noun": "office chair", "colour": "blue", "material": "fabric", "features": ["wheels"]}),
        (0.08, {"noun": "office chair", "colour": "gray", "material": "fabric", "features": ["armrests", "wheels"]}),
        (0.05, {"noun": "executive chair", "colour": "black", "material": "leather", "features": ["high back"]}),
        (0.05, {"noun": "stacking chair", "colour": "black", "material": "plastic", "features": ["metal legs"]}),
        (0.05, {"noun": "rolling stool", "colour": "black", "material": "padded", "features": ["chrome base"]}),
    ],
    "desk": [
        (0.65, {"noun": "cubicle desk", "colour": "gray", "material": "laminate", "features": ["metal legs"]}),
        (0.22, {"noun": "desk", "colour": "light-brown", "material": "wooden", "features": ["drawers"]}),
        (0.13, {"noun": "standing desk", "colour": "white", "material": "laminate", "features": ["adjustable frame"]}),
    ],
    "monitor": [
        (0.55, {"noun": "monitor", "colour": "black", "material": "", "brand": "Dell", "features": []}),
        (0.15, {"noun": "monitor", "colour": "black", "material": "", "brand": "LG", "features": []}),
        (0.10, {"noun": "monitor", "colour": "silver", "material": "", "brand": "Samsung", "features": ["thin bezel"]}),
        (
            0.10,
            {
                "noun": "monitor",
                "colour": "black",
                "material": "",
                "brand": "Dell",
                "features": ["sticky notes on the bezel"],
            },
        ),
        (
            0.10,
            {
                "noun": "ultrawide monitor",
                "colour": "black",
                "material": "",
                "brand": "LG",
                "features": ["curved screen"],
            },
        ),
    ],
    "computer": [
        (0.65, {"noun": "computer tower", "colour": "black", "material": "", "brand": "Dell", "features": []}),
        (0.15, {"noun": "computer tower", "colour": "silver", "material": "metal", "brand": "HP", "features": []}),
        (0.10, {"noun": "gaming PC tower", "colour": "black", "material": "glass-panel", "features": ["RGB lights"]}),
        (0.10, {"noun": "computer tower", "colour": "white", "material": "", "features": ["stickers"]}),
    ],
    "cabinet": [
        (0.40, {"noun": "filing cabinet", "colour": "gray", "material": "metal", "features": ["drawers"]}),
        (0.25, {"noun": "storage cabinet", "colour": "gray", "material": "metal", "features": ["two doors"]}),
        (
            0.10,
            {
                "noun": "flammables storage cabinet",
                "colour": "yellow",
                "material": "metal",
                "features": ["warning labels"],
                "text": "JUSTRITE FLAMMABLE KEEP FIRE AWAY",
                "text_scale": 1.0,
            },
        ),
        (0.10, {"noun": "tool cabinet", "colour": "red", "material": "metal", "features": ["wheels", "drawers"]}),
        (0.15, {"noun": "cabinet", "colour": "light-brown", "material": "wooden", "features": ["doors"]}),
    ],
    "whiteboard": [
        (0.6, {"noun": "whiteboard", "colour": "white", "material": "", "features": ["marker tray"]}),
        (0.2, {"noun": "whiteboard", "colour": "white", "material": "", "features": ["checkerboard AprilTag markers"]}),
        (0.2, {"noun": "rolling whiteboard", "colour": "white", "material": "", "features": ["metal frame", "wheels"]}),
    ],
    "door": [
        (
            0.55,
            {
                "noun": "door",
                "colour": "light-brown",
                "material": "wooden",
                "features": ["rectangular glass panel", "silver handle", "metal kick plate"],
            },
        ),
        (0.25, {"noun": "door", "colour": "brown", "material": "wooden", "features": ["silver handle"]}),
        (0.10, {"noun": "door", "colour": "orange", "material": "wooden", "features": ["metal kick plate"]}),
        (0.10, {"noun": "door", "colour": "gray", "material": "metal", "features": ["push bar"]}),
    ],
    "robot": [
        (
            0.30,
            {
                "noun": "quadruped robot",
                "colour": "black",
                "material": "",
                "brand": "Unitree",
                "features": ["four legs"],
            },
        ),
        (
            0.25,
            {
                "noun": "mobile robot base",
                "colour": "white-blue",
                "material": "",
                "features": ["red robotic arm", "blue cables"],
            },
        ),
        (
            0.20,
            {
                "noun": "robotic arm",
                "colour": "gray",
                "material": "metal",
                "brand": "UR5",
                "features": ["blue joint caps"],
            },
        ),
        (0.15, {"noun": "TurtleBot", "colour": "black", "material": "", "features": ["lidar on top"]}),
        (0.10, {"noun": "humanoid robot", "colour": "white", "material": "", "features": ["black face screen"]}),
    ],
    "bike": [
        (0.3, {"noun": "road bike", "colour": "red", "material": "", "features": ["drop handlebars"]}),
        (0.3, {"noun": "mountain bike", "colour": "black", "material": "", "features": ["knobby tires"]}),
        (0.2, {"noun": "bicycle", "colour": "blue", "material": "", "features": ["front basket"]}),
        (0.2, {"noun": "bicycle", "colour": "white", "material": "", "features": ["helmet hanging on handlebar"]}),
    ],
    "banner": [
        (0.6, {"noun": "banner", "colour": "red", "material": "fabric", "features": [], "text_scale": 2.5}),
        (
            0.4,
            {
                "noun": "research poster",
                "colour": "white",
                "material": "paper",
                "features": ["plots and figures"],
                "text_scale": 1.2,
            },
        ),
    ],
    "bin": [
        (0.5, {"noun": "trash bin", "colour": "gray", "material": "plastic", "features": []}),
        (
            0.3,
            {
                "noun": "recycling bin",
                "colour": "blue",
                "material": "plastic",
                "features": [],
                "text": "RECYCLE",
                "text_scale": 0.8,
            },
        ),
        (0.2, {"noun": "storage bin", "colour": "black", "material": "plastic", "features": ["lid"]}),
    ],
    "sign": [
        (1.0, {"noun": "sign", "colour": "blue-white", "material": "plastic", "features": [], "text_scale": 0.8}),
    ],
    "nameplate": [
        (1.0, {"noun": "name card", "colour": "white", "material": "paper", "features": [], "text_scale": 0.45}),
    ],
    "partition": [
        (0.8, {"noun": "cubicle partition", "colour": "gray", "material": "fabric", "features": []}),
        (0.2, {"noun": "cubicle partition", "colour": "blue", "material": "fabric", "features": ["pinned papers"]}),
    ],
    "extinguisher": [
        (0.7, {"noun": "fire extinguisher cabinet", "colour": "red", "material": "metal", "features": ["glass front"]}),
        (0.3, {"noun": "emergency cabinet", "colour": "white", "material": "metal", "features": ["red cross"]}),
    ],
    "fridge": [
        (0.5, {"noun": "refrigerator", "colour": "black", "material": "", "features": ["papers on the door"]}),
        (0.5, {"noun": "mini fridge", "colour": "white", "material": "", "features": []}),
    ],
    "printer": [
        (0.6, {"noun": "laser printer", "colour": "white", "material": "", "brand": "HP", "features": ["paper tray"]}),
        (
            0.4,
            {
                "noun": "3D printer",
                "colour": "orange-black",
                "material": "",
                "brand": "Prusa",
                "features": ["filament spool"],
            },
        ),
    ],
    "workbench": [
        (
            1.0,
            {
                "noun": "workbench",
                "colour": "light-brown",
                "material": "wood and metal",
                "features": ["tools", "pegboard"],
            },
        ),
    ],
    "bookshelf": [
        (0.6, {"noun": "bookshelf", "colour": "light-brown", "material": "wooden", "features": ["books", "binders"]}),
        (0.4, {"noun": "wire shelving", "colour": "silver", "material": "metal", "features": ["cardboard boxes"]}),
    ],
    "couch": [(1.0, {"noun": "couch", "colour": "gray", "material": "fabric", "features": ["cushions"]})],
    "table": [
        (0.6, {"noun": "meeting table", "colour": "white", "material": "laminate", "features": ["metal legs"]}),
        (0.4, {"noun": "table", "colour": "light-brown", "material": "wooden", "features": []}),
    ],
    "tv": [(1.0, {"noun": "wall-mounted TV", "colour": "black", "material": "", "features": []})],
    "plant": [
        (0.6, {"noun": "potted plant", "colour": "green", "material": "", "features": ["white pot"]}),
        (0.4, {"noun": "snake plant", "colour": "green", "material": "", "features": ["gray pot"]}),
    ],
    "box": [
        (0.6, {"noun": "cardboard box", "colour": "brown", "material": "cardboard", "features": ["shipping label"]}),
        (0.2, {"noun": "plywood crate", "colour": "tan", "material": "plywood", "features": ["latch"]}),
        (0.2, {"noun": "plastic storage tote", "colour": "clear", "material": "plastic", "features": ["lid"]}),
    ],
    "bulletin": [(1.0, {"noun": "bulletin board", "colour": "brown", "material": "cork", "features": ["flyers"]})],
    "window": [
        (0.7, {"noun": "window", "colour": "white", "material": "", "features": ["blinds"]}),
        (0.3, {"noun": "window", "colour": "", "material": "glass", "features": ["view outside"]}),
    ],
    "fountain": [
        (1.0, {"noun": "water fountain", "colour": "silver", "material": "steel", "features": ["bottle filler"]})
    ],
}

DYNAMIC_MODELS: dict[str, list[Model]] = {
    "person": [
        (0.25, {"noun": "person", "colour": "blue", "material": "", "features": ["hoodie"]}),
        (0.2, {"noun": "person", "colour": "black", "material": "", "features": ["t-shirt", "jeans"]}),
        (0.2, {"noun": "person", "colour": "gray", "material": "", "features": ["sweater"]}),
        (0.2, {"noun": "person", "colour": "white", "material": "", "features": ["shirt", "backpack"]}),
        (0.15, {"noun": "person", "colour": "green", "material": "", "features": ["jacket", "laptop"]}),
    ],
    "jacket": [
        (0.5, {"noun": "jacket", "colour": "gray", "material": "", "features": ["draped over a chair"]}),
        (0.5, {"noun": "jacket", "colour": "black", "material": "puffer", "features": ["hanging on a chair"]}),
    ],
    "backpack": [
        (0.6, {"noun": "backpack", "colour": "black", "material": "", "features": []}),
        (0.4, {"noun": "backpack", "colour": "red", "material": "", "features": []}),
    ],
    "mug": [(1.0, {"noun": "coffee mug", "colour": "white", "material": "ceramic", "features": []})],
    "cart": [
        (0.7, {"noun": "utility cart", "colour": "gray", "material": "metal", "features": ["two shelves"]}),
        (0.3, {"noun": "rolling cart", "colour": "black", "material": "plastic", "features": ["boxes on it"]}),
    ],
}

PERSON_NAMES = (
    "A. Sharma",
    "J. Chen",
    "M. Garcia",
    "P. Iyer",
    "S. Okafor",
    "L. Novak",
    "R. Kim",
    "T. Nguyen",
    "D. Cohen",
    "K. Patel",
    "E. Rossi",
    "H. Tanaka",
    "N. Singh",
    "O. Adeyemi",
    "F. Muller",
    "C. Silva",
    "B. Haddad",
    "Y. Zhang",
    "V. Petrov",
    "I. Costa",
    "G. Moreau",
    "Z. Ali",
    "W. Brown",
    "Q. Le",
)
WHITEBOARD_NOTES = (
    "VLA",
    "ROS2 TODO",
    "SLAM",
    "DEADLINE FRI",
    "LAB MEETING 3PM",
    "KALMAN FILTER",
    "MPC",
    "PARTICLE FILTER",
    "ICRA",
    "GO1 GAIT",
    "DIFFUSION POLICY",
    "CALIBRATION",
    "SIM2REAL",
    "BUG BASH",
    "DEMO DAY",
)
BANNER_TEXTS = (
    "WE DO THIS NOT BECAUSE IT IS EASY",
    "ROBOTICS LAB",
    "THINK BIG BUILD SMALL",
    "HACKATHON 2024",
    "WELCOME TO THE AUTONOMY LAB",
    "SAFETY FIRST",
)

HALLUCINATIONS = (
    "gray storage cabinet",
    "black office chair",
    "cardboard box",
    "wall outlet",
    "power strip",
    "ceiling light panel",
    "bundle of cables",
    "poster on the wall",
    "black computer tower",
    "white cabinet",
    "window blinds",
    "ventilation grille",
    "light switch",
    "gray desk",
    "small shelf",
    "thermostat",
)
"""Plausible objects a VLM invents (shadows, reflections, wall texture read as an object)."""

NOUN_SYNONYMS: dict[str, tuple[str, ...]] = {
    "office chair": ("desk chair", "swivel chair", "rolling chair", "task chair", "chair"),
    "executive chair": ("leather office chair", "high-back chair"),
    "stacking chair": ("plastic chair", "chair"),
    "rolling stool": ("stool", "lab stool"),
    "cubicle desk": ("desk", "workstation desk", "office desk", "work surface"),
    "desk": ("office desk", "work desk", "table"),
    "standing desk": ("sit-stand desk", "adjustable desk"),
    "monitor": ("computer monitor", "screen", "display", "computer screen"),
    "ultrawide monitor": ("wide monitor", "curved monitor"),
    "computer tower": ("desktop computer", "PC tower", "computer case", "desktop PC"),
    "gaming PC tower": ("PC tower", "computer case"),
    "filing cabinet": ("file cabinet", "drawer cabinet", "metal cabinet"),
    "storage cabinet": ("cabinet", "metal cabinet", "supply cabinet"),
    "flammables storage cabinet": ("flammables cabinet", "safety cabinet", "flammable storage cabinet"),
    "tool cabinet": ("tool chest", "rolling tool cabinet"),
    "cabinet": ("cupboard", "storage cabinet"),
    "whiteboard": ("white board", "dry-erase board", "marker board"),
    "rolling whiteboard": ("mobile whiteboard", "whiteboard on wheels"),
    "door": ("doorway door", "office door"),
    "quadruped robot": ("robot dog", "legged robot", "quadruped"),
    "mobile robot base": ("mobile robot", "wheeled robot base", "robot platform"),
    "robotic arm": ("robot arm", "manipulator arm"),
    "TurtleBot": ("small mobile robot", "turtlebot robot"),
    "humanoid robot": ("humanoid", "robot"),
    "road bike": ("bicycle", "bike"),
    "mountain bike": ("bicycle", "bike", "MTB"),
    "bicycle": ("bike",),
    "banner": ("fabric banner", "hanging banner", "wall banner"),
    "research poster": ("poster", "academic poster"),
    "trash bin": ("trash can", "waste bin", "garbage can"),
    "recycling bin": ("recycle bin", "recycling container"),
    "storage bin": ("plastic bin", "tote"),
    "sign": ("wall sign", "door sign", "room sign", "placard"),
    "name card": ("name tag", "name plate", "paper label"),
    "cubicle partition": ("cubicle wall", "partition panel", "divider"),
    "fire extinguisher cabinet": ("fire extinguisher box", "extinguisher cabinet"),
    "emergency cabinet": ("first aid cabinet", "wall cabinet"),
    "refrigerator": ("fridge",),
    "mini fridge": ("small fridge", "compact refrigerator"),
    "laser printer": ("printer", "office printer"),
    "3D printer": ("3-D printer", "FDM printer"),
    "workbench": ("work bench", "work table"),
    "bookshelf": ("bookcase", "shelf"),
    "wire shelving": ("metal shelving", "wire rack", "shelving unit"),
    "couch": ("sofa",),
    "meeting table": ("conference table", "table"),
    "table": ("wooden table",),
    "wall-mounted TV": ("TV screen", "flat screen TV", "television", "large display"),
    "potted plant": ("plant", "houseplant"),
    "snake plant": ("potted plant", "plant"),
    "cardboard box": ("box", "shipping box"),
    "plywood crate": ("wooden crate", "crate"),
    "plastic storage tote": ("plastic bin", "storage box"),
    "bulletin board": ("cork board", "notice board"),
    "water fountain": ("drinking fountain", "bottle filling station"),
    "window": ("window with blinds", "glass window", "large window"),
    "person": ("man", "woman", "person walking", "student"),
    "jacket": ("coat", "sweater"),
    "backpack": ("bag", "rucksack"),
    "coffee mug": ("mug", "cup"),
    "utility cart": ("cart", "service cart", "trolley"),
    "rolling cart": ("cart", "trolley"),
}

COLOUR_SYNONYMS: dict[str, tuple[str, ...]] = {
    "gray": ("grey", "light gray", "dark gray"),
    "light-brown": ("tan", "light brown", "beige", "light wood"),
    "brown": ("dark brown", "wood-colored"),
    "black": ("dark", "matte black"),
    "white": ("off-white",),
    "silver": ("silver-gray", "gray"),
    "blue": ("dark blue", "navy"),
    "white-blue": ("white and blue", "blue-white"),
    "blue-white": ("blue and white", "white-on-blue"),
    "orange-black": ("black and orange", "orange"),
    "yellow": ("bright yellow",),
    "red": ("bright red", "dark red"),
    "tan": ("light brown", "beige"),
    "green": ("dark green",),
    "clear": ("transparent",),
}
COLOUR_CONFUSIONS: dict[str, tuple[str, ...]] = {
    "gray": ("silver", "black", "white"),
    "black": ("gray", "dark blue"),
    "light-brown": ("orange", "brown"),
    "brown": ("light-brown", "orange"),
    "white": ("gray", "silver"),
    "silver": ("gray", "white"),
    "blue": ("black", "gray"),
    "orange": ("light-brown", "red"),
    "red": ("orange",),
    "yellow": ("orange",),
}
MATERIAL_SYNONYMS: dict[str, tuple[str, ...]] = {
    "mesh": ("mesh-back", "mesh backed"),
    "wooden": ("wood", "wood-grain"),
    "metal": ("steel", "metallic"),
    "laminate": ("laminated", "melamine"),
    "fabric": ("upholstered", "cloth"),
    "plastic": ("molded plastic",),
    "leather": ("faux leather",),
    "padded": ("cushioned",),
    "cardboard": ("corrugated",),
}
CLASS_CONFUSIONS: dict[str, tuple[str, ...]] = {
    "filing cabinet": ("dresser", "locker"),
    "storage cabinet": ("locker", "wardrobe"),
    "monitor": ("TV", "laptop screen"),
    "whiteboard": ("projector screen", "bulletin board"),
    "cubicle desk": ("table", "counter"),
    "computer tower": ("speaker", "printer"),
    "office chair": ("stool", "armchair"),
    "cubicle partition": ("wall panel", "whiteboard"),
    "trash bin": ("bucket", "storage bin"),
    "bookshelf": ("cabinet",),
    "sign": ("poster", "label"),
    "door": ("wall panel", "cabinet door"),
    "refrigerator": ("cabinet", "locker"),
}


def draw_attributes(cls: str, rng: np.random.Generator, models: dict[str, list[Model]] | None = None) -> dict[str, Any]:
    """A copy of one attribute set of ``cls``, drawn by the models' weights."""
    table = (models or MODELS)[cls]
    weights = np.array([w for w, _ in table], dtype=np.float64)
    chosen = table[int(rng.choice(len(table), p=weights / weights.sum()))][1]
    attrs = {k: (list(v) if isinstance(v, list) else v) for k, v in chosen.items()}
    attrs.setdefault("features", [])
    return attrs


def canonical_description(attrs: dict[str, Any]) -> str:
    """The ground-truth description (what a careful human would write; the VLM never copies it)."""
    words = [attrs.get("colour", ""), attrs.get("material", ""), attrs.get("brand", ""), attrs["noun"]]
    text = " ".join(w for w in words if w)
    features = list(attrs.get("features", []))
    if attrs.get("state"):
        features.append(attrs["state"])
    if features:
        text += " with " + (", ".join(features[:-1]) + " and " + features[-1] if len(features) > 1 else features[0])
    if attrs.get("text"):
        text += f" reading '{attrs['text']}'"
    return text
