"""Unit types of MicroBattle, with the StarCraft II / SMAX numbers they come from.

Every number is in SC2 "Faster" game-speed units (distances in map cells, times in real
seconds), the convention of Liquipedia's unit pages and of JaxMARL's SMAX
(``jaxmarl/environments/smax/smax_env.py``, Rutherford et al., 2023). Sources, per field:

* **marine, marauder, stalker, zealot, zergling, hydralisk** — hit points (hp + shields),
  damage, attack range, sight range, speed and weapon cooldown are SMAX's values, so that the
  six shared unit types fight as in SMAX (SMAX gives marines 9 damage where SC2 gives 6, makes
  melee range 2, and folds shields into hit points). We split SMAX's protoss hit points into SC2's
  hp/shield pools (stalker 80 + 80 = 160, zealot 100 + 50 = 150) and add SC2's armor and its bonus
  damage against armored targets (marauder +10, stalker +5), from Liquipedia (LotV).
* **medivac** (Liquipedia): 150 hp, 1 armor, heals 12.6 hp/s at range 4, speed 3.5, sight 11,
  flying; heals biological units only and cannot heal itself or other medivacs (SMAC's rule).
  SC2's energy cost of healing is not modelled.
* **colossus** (Liquipedia): 200 hp + 150 shields, 1 armor, 2 × 10 (+5 vs light) per attack
  (modelled as one hit of 20, +10 vs light), cooldown 1.07, range 7, sight 10, speed 3.15. SC2's
  line-shaped splash is modelled as an area: every ground enemy within ``splash_radius`` 1.4 of
  the target (half the SC2 beam width, an assumption) takes the full damage.
* **baneling** (Liquipedia): 30 hp, 16 (+19 vs light) damage, splash radius 2.2 around itself,
  speed 3.5 (without Centrifugal Hooks), sight 8; it explodes (and dies) on its first attack.
  Contact range is modelled as SMAX's melee range 2.
* **spine crawler** (Liquipedia): 300 hp, 2 armor, 25 (+5 vs armored), cooldown 1.32, range 7,
  sight 11, rooted (speed 0), ground targets only.
* **shields** (Liquipedia "Plasma Shield"): regenerate at 2 per game second after 10 game
  seconds without damage, i.e. 2.8/s after 7.14 s at Faster speed; shield armor 0.

Examples:
    >>> from torchrl_statebelief.envs.microbattle.units import UNIT_TYPES
    >>> stalker = UNIT_TYPES["stalker"]
    >>> stalker.hp, stalker.shield, stalker.armor, stalker.damage_against(UNIT_TYPES["stalker"])
    (80.0, 80.0, 1.0, 18.0)
    >>> sorted(UNIT_TYPES)[:3]
    ['baneling', 'colossus', 'hydralisk']
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

__all__ = [
    "SHIELD_REGEN_DELAY",
    "SHIELD_REGEN_RATE",
    "UNIT_TYPES",
    "UnitType",
    "unit_type",
]

SHIELD_REGEN_RATE = 2.8
"""Shield points regenerated per second (2 per game second at Faster speed, Liquipedia)."""
SHIELD_REGEN_DELAY = 10.0 / 1.4
"""Seconds without damage before shields regenerate (10 game seconds at Faster speed, Liquipedia)."""

_ATTRIBUTES = frozenset({"light", "armored", "biological", "mechanical", "massive", "structure"})


@dataclass(frozen=True)
class UnitType:
    """One unit type: its combat numbers and how it acts.

    Args:
        name: the key in :data:`UNIT_TYPES`.
        hp: maximal hit points.
        shield: maximal (protoss) shields, absorbed before hit points, regenerating.
        armor: subtracted from every hit that reaches hit points (a hit deals at least 0.5).
        damage: damage of one attack (0 for units without a weapon).
        bonus_damage: extra damage against targets with the attribute ``bonus_vs``.
        bonus_vs: an attribute (``"armored"``, ``"light"``) or ``None``.
        attack_range: centre-to-centre distance within which the unit attacks (or heals).
        sight_range: what the unit observes.
        speed: distance per second (0: static).
        cooldown: seconds between two attacks.
        radius: collision radius.
        attributes: SC2 attributes among light, armored, biological, mechanical, massive, structure.
        air: a flying unit (ignores walls and ground collisions, only anti-air weapons hit it).
        hits_air: whether its weapon can target flying units.
        heal_rate: hit points per second healed on a biological ally (medivac), 0 otherwise.
        splash_radius: area damage radius (0: single target).
        splash_on_self: the splash is centred on the attacker (baneling) instead of the target.
        suicide: the unit dies when it attacks (baneling).
        source: where the numbers come from.
    """

    name: str
    hp: float
    shield: float = 0.0
    armor: float = 0.0
    damage: float = 0.0
    bonus_damage: float = 0.0
    bonus_vs: str | None = None
    attack_range: float = 0.0
    sight_range: float = 9.0
    speed: float = 0.0
    cooldown: float = 0.0
    radius: float = 0.5
    attributes: frozenset[str] = field(default_factory=frozenset)
    air: bool = False
    hits_air: bool = False
    heal_rate: float = 0.0
    splash_radius: float = 0.0
    splash_on_self: bool = False
    suicide: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        unknown = set(self.attributes) - _ATTRIBUTES
        if unknown:
            raise ValueError(
                f"unit {self.name!r}: unknown attributes {sorted(unknown)}; known: {sorted(_ATTRIBUTES)}."
            )
        if self.hp <= 0:
            raise ValueError(f"unit {self.name!r}: hp must be positive, got {self.hp}.")
        for name in (
            "shield",
            "armor",
            "damage",
            "bonus_damage",
            "attack_range",
            "speed",
            "cooldown",
            "heal_rate",
        ):
            if getattr(self, name) < 0:
                raise ValueError(
                    f"unit {self.name!r}: {name} must be non-negative, got {getattr(self, name)}."
                )
        if self.sight_range <= 0 or self.radius <= 0:
            raise ValueError(f"unit {self.name!r}: sight_range and radius must be positive.")
        if self.bonus_vs is not None and self.bonus_vs not in _ATTRIBUTES:
            raise ValueError(f"unit {self.name!r}: bonus_vs must be an attribute, got {self.bonus_vs!r}.")
        if self.heal_rate > 0 and self.damage > 0:
            raise ValueError(f"unit {self.name!r}: a unit either heals or attacks, not both.")

    @property
    def is_healer(self) -> bool:
        """Whether the unit heals allies instead of attacking (its attack actions target allies)."""
        return self.heal_rate > 0

    @property
    def biological(self) -> bool:
        """Whether a medivac can heal the unit."""
        return "biological" in self.attributes

    def damage_against(self, target: UnitType) -> float:
        """Raw damage of one attack on ``target``, before armor and shields (0 if it cannot hit it).

        Args:
            target: the unit type hit.
        """
        if self.is_healer or self.damage == 0 or (target.air and not self.hits_air):
            return 0.0
        bonus = self.bonus_damage if self.bonus_vs is not None and self.bonus_vs in target.attributes else 0.0
        return float(self.damage + bonus)

    def can_attack(self, target: UnitType) -> bool:
        """Whether the unit's weapon can target ``target`` (ground/air)."""
        return self.damage_against(target) > 0

    def can_heal(self, target: UnitType) -> bool:
        """Whether the unit (a healer) can heal ``target``: biological, not flying."""
        return self.is_healer and target.biological and not target.air


_LIQ = "Liquipedia (SC2 LotV, Faster speed)"
_SMAX = (
    "SMAX (JaxMARL smax_env.py) hp/damage/range/sight/speed/cooldown/radius; armor, bonus, shield split: "
    + _LIQ
)

_TYPES = (
    UnitType(
        "marine",
        hp=45.0,
        armor=0.0,
        damage=9.0,
        attack_range=5.0,
        sight_range=9.0,
        speed=3.15,
        cooldown=0.61,
        radius=0.375,
        attributes=frozenset({"light", "biological"}),
        hits_air=True,
        source=_SMAX,
    ),
    UnitType(
        "marauder",
        hp=125.0,
        armor=1.0,
        damage=10.0,
        bonus_damage=10.0,
        bonus_vs="armored",
        attack_range=6.0,
        sight_range=10.0,
        speed=2.25,
        cooldown=1.07,
        radius=0.5625,
        attributes=frozenset({"armored", "biological"}),
        source=_SMAX,
    ),
    UnitType(
        "stalker",
        hp=80.0,
        shield=80.0,
        armor=1.0,
        damage=13.0,
        bonus_damage=5.0,
        bonus_vs="armored",
        attack_range=6.0,
        sight_range=10.0,
        speed=4.13,
        cooldown=1.87,
        radius=0.625,
        attributes=frozenset({"armored", "mechanical"}),
        hits_air=True,
        source=_SMAX,
    ),
    UnitType(
        "zealot",
        hp=100.0,
        shield=50.0,
        armor=1.0,
        damage=8.0,
        attack_range=2.0,
        sight_range=9.0,
        speed=3.15,
        cooldown=0.86,
        radius=0.5,
        attributes=frozenset({"light", "biological"}),
        source=_SMAX,
    ),
    UnitType(
        "zergling",
        hp=35.0,
        armor=0.0,
        damage=5.0,
        attack_range=2.0,
        sight_range=8.0,
        speed=4.13,
        cooldown=0.5,
        radius=0.375,
        attributes=frozenset({"light", "biological"}),
        source=_SMAX,
    ),
    UnitType(
        "hydralisk",
        hp=80.0,
        armor=0.0,
        damage=12.0,
        attack_range=5.0,
        sight_range=9.0,
        speed=3.15,
        cooldown=0.59,
        radius=0.625,
        attributes=frozenset({"light", "biological"}),
        hits_air=True,
        source=_SMAX,
    ),
    UnitType(
        "medivac",
        hp=150.0,
        armor=1.0,
        attack_range=4.0,
        sight_range=11.0,
        speed=3.5,
        radius=0.75,
        attributes=frozenset({"armored", "mechanical"}),
        air=True,
        heal_rate=12.6,
        source=_LIQ,
    ),
    UnitType(
        "colossus",
        hp=200.0,
        shield=150.0,
        armor=1.0,
        damage=20.0,
        bonus_damage=10.0,
        bonus_vs="light",
        attack_range=7.0,
        sight_range=10.0,
        speed=3.15,
        cooldown=1.07,
        radius=1.0,
        attributes=frozenset({"armored", "mechanical", "massive"}),
        splash_radius=1.4,
        source=_LIQ + "; 2x(10+5 light) as one hit; line splash modelled as radius 1.4 around the target",
    ),
    UnitType(
        "baneling",
        hp=30.0,
        armor=0.0,
        damage=16.0,
        bonus_damage=19.0,
        bonus_vs="light",
        attack_range=2.0,
        sight_range=8.0,
        speed=3.5,
        cooldown=0.0,
        radius=0.375,
        attributes=frozenset({"biological"}),
        splash_radius=2.2,
        splash_on_self=True,
        suicide=True,
        source=_LIQ + "; contact range modelled as SMAX's melee range 2",
    ),
    UnitType(
        "spine_crawler",
        hp=300.0,
        armor=2.0,
        damage=25.0,
        bonus_damage=5.0,
        bonus_vs="armored",
        attack_range=7.0,
        sight_range=11.0,
        speed=0.0,
        cooldown=1.32,
        radius=1.0,
        attributes=frozenset({"armored", "biological", "structure"}),
        source=_LIQ + "; rooted",
    ),
)

UNIT_TYPES: MappingProxyType[str, UnitType] = MappingProxyType({unit.name: unit for unit in _TYPES})
"""Every unit type by name (read-only). Their order (``TYPE_ORDER``) fixes the type one-hot layout."""

TYPE_ORDER: tuple[str, ...] = tuple(unit.name for unit in _TYPES)


def unit_type(name: str) -> UnitType:
    """Returns the unit type called ``name``.

    Args:
        name: a key of :data:`UNIT_TYPES`.

    Raises:
        ValueError: an unknown name (the message lists the known ones).
    """
    try:
        return UNIT_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown unit type {name!r}; known unit types: {', '.join(TYPE_ORDER)}.") from None
