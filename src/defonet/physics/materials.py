"""Isotropic linear-elastic materials, each number with its source.

Values are representative mid-range figures; real boards vary by grade and moisture, which is
why a custom `Material(...)` is as good as a registered one everywhere. The plank materials a
robot meets in a building also carry a typical board thickness (`typical_thickness_m`), so
`--material mdf` alone names a plank a `planks` model can be conditioned on
(`plank_condition`); an explicit thickness overrides it.
"""

from __future__ import annotations

from dataclasses import dataclass

from defonet.errors import ConfigError, UserError


@dataclass(frozen=True)
class Material:
    name: str
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_m3: float
    source: str = ""
    #: a common board/sheet thickness of this material (None: no typical plank, e.g. foams)
    typical_thickness_m: float | None = None

    def __post_init__(self) -> None:
        if not self.youngs_modulus_pa > 0:
            raise ConfigError(
                f"material {self.name!r}: youngs_modulus_pa must be positive, "
                f"got {self.youngs_modulus_pa!r}"
            )
        # ν = 0.5 is incompressible: λ → ∞ and the displacement formulation locks.
        if not -1.0 < self.poisson_ratio < 0.5:
            raise ConfigError(
                f"material {self.name!r}: poisson_ratio must lie in (-1, 0.5), "
                f"got {self.poisson_ratio!r}"
            )
        if not self.density_kg_m3 > 0:
            raise ConfigError(
                f"material {self.name!r}: density_kg_m3 must be positive, got {self.density_kg_m3!r}"
            )
        if self.typical_thickness_m is not None and not self.typical_thickness_m > 0:
            raise ConfigError(f"material {self.name!r}: typical_thickness_m must be positive, "
                              f"got {self.typical_thickness_m!r}")

    @property
    def lame_lambda_pa(self) -> float:
        e, nu = self.youngs_modulus_pa, self.poisson_ratio
        return e * nu / ((1 + nu) * (1 - 2 * nu))

    @property
    def shear_modulus_pa(self) -> float:
        return self.youngs_modulus_pa / (2 * (1 + self.poisson_ratio))

    def to_dict(self) -> dict:
        return {"name": self.name, "youngs_modulus_pa": self.youngs_modulus_pa,
                "poisson_ratio": self.poisson_ratio, "density_kg_m3": self.density_kg_m3,
                "source": self.source,
                **({} if self.typical_thickness_m is None
                   else {"typical_thickness_m": self.typical_thickness_m})}

    @classmethod
    def from_dict(cls, data: dict) -> Material:
        try:
            return cls(str(data["name"]), float(data["youngs_modulus_pa"]),
                       float(data["poisson_ratio"]), float(data["density_kg_m3"]),
                       str(data.get("source", "")),
                       None if data.get("typical_thickness_m") is None
                       else float(data["typical_thickness_m"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"material definition is malformed: {exc!r}") from None


MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        Material("aluminium", 69e9, 0.33, 2700.0,
                 "6061-T6 aluminium alloy: ASM Aerospace Specification Metals data sheet "
                 "(E = 68.9 GPa, nu = 0.33, 2.70 g/cm3); 5 mm plate: EN 485-4 standard "
                 "sheet thickness, the paper's aluminium plank",
                 typical_thickness_m=0.005),
        Material("plywood", 5.8e9, 0.30, 550.0,
                 "thin softwood/poplar plywood, effective bending modulus along the face grain "
                 "4-9 GPa (USDA Wood Handbook FPL-GTR-282, ch. 11); 5.8 GPa chosen so a 6 mm, "
                 "0.3 m wide board on a 0.6 m span sags ~1.6 cm under 111 N at mid-span; nu ~0.3 isotropic "
                 "approximation; density 500-600 kg/m3; 5.5 mm: a nominal 6 mm sheet as sold "
                 "(EN 315 thickness tolerance), the paper's plywood plank",
                 typical_thickness_m=0.0055),
        Material("mdf", 3.5e9, 0.25, 750.0,
                 "medium-density fibreboard, general purpose for dry use (EN 622-5, MDF type: "
                 "bending modulus >= 2.5-2.7 GPa at 6-19 mm; 3-4 GPa typical in manufacturers' "
                 "declarations); nu ~0.25 in plane (Ganev et al., Wood Fiber Sci. 37, 2005); "
                 "700-800 kg/m3; 12 mm: the commonest sheet thickness (EN 622-5 tables)",
                 typical_thickness_m=0.012),
        Material("pine", 10e9, 0.35, 500.0,
                 "clear pine along the grain at 12 % moisture, MOE 8.5 GPa (eastern white) to "
                 "13.7 GPa (longleaf) (USDA Wood Handbook FPL-GTR-282, table 5-3a; a knotty "
                 "board is softer); nu_LR 0.33-0.40 for pines (same handbook, table 5-2); "
                 "specific gravity ~0.4-0.55; 18 mm: a planed 3/4 in (19 mm nominal) board",
                 typical_thickness_m=0.018),
        Material("osb", 4.9e9, 0.30, 620.0,
                 "oriented strand board OSB/3 along the major axis: bending modulus >= 3.5 GPa "
                 "(EN 300, table 3), 4.9 GPa characteristic mean (EN 12369-1, table 2, OSB/3); "
                 "nu ~0.3 isotropic approximation; 600-650 kg/m3; 11 mm: a common sheathing "
                 "thickness (EN 300 grades 10-18 mm)",
                 typical_thickness_m=0.011),
        Material("polycarbonate", 2.35e9, 0.37, 1200.0,
                 "solid polycarbonate sheet: tensile modulus 2.35 GPa, Poisson's ratio 0.37, "
                 "1.20 g/cm3 (Covestro Makrolon GP data sheet, ISO 527-1/-2, ISO 1183); "
                 "6 mm: a standard glazing sheet",
                 typical_thickness_m=0.006),
        Material("acrylic", 3.2e9, 0.37, 1190.0,
                 "cast PMMA sheet: tensile modulus 3.2-3.3 GPa, Poisson's ratio 0.37, "
                 "1.19 g/cm3 (Roehm PLEXIGLAS GS data sheet, ISO 527, ISO 1183); 5 mm: a "
                 "standard sheet",
                 typical_thickness_m=0.005),
        Material("solid_wood", 11e9, 0.35, 600.0,
                 "clear softwood (e.g. Douglas fir/pine) along the grain, E_L 9-13 GPa "
                 "(USDA Wood Handbook FPL-GTR-282, table 5-3a); nu_LR ~0.35"),
        Material("steel", 200e9, 0.30, 7850.0,
                 "structural carbon steel (EN 1993-1-1 §3.2.6: E = 210 GPa design value; "
                 "200 GPa typical), nu = 0.3, 7850 kg/m3; 3 mm: a common checker/tread plate "
                 "(EN 10029 plate thicknesses from 3 mm)",
                 typical_thickness_m=0.003),
        Material("pu_foam_soft", 60e3, 0.30, 30.0,
                 "soft flexible polyurethane foam: compressive modulus 10 kPa-1 MPa "
                 "(Gibson & Ashby, Cellular Solids, 2nd ed., ch. 5); 60 kPa chosen so that on 8 cm of "
                 "it a Turtlebot 2 side wheel sinks 1.25 cm unloaded and 1.94 cm with 5 kg "
                 "(hyperfoam contact FEM), either side of the 1.5 cm clearance; nu ~0.3 for "
                 "open-cell foam at small strain (Gibson & Ashby ch. 5)"),
        Material("pu_foam_firm", 300e3, 0.30, 45.0,
                 "firm polyurethane foam (mattress/packaging grade), 0.1-1 MPa "
                 "(Gibson & Ashby, Cellular Solids, ch. 5); nu ~0.3"),
    )
}

#: The plank materials of the robot's table (`defonet predict --material NAME`): those with
#: a typical thickness.
PLANK_MATERIALS = tuple(sorted(n for n, m in MATERIALS.items()
                               if m.typical_thickness_m is not None))


def get_material(name: str | Material) -> Material:
    """The registered material called `name` (a `Material` passes through unchanged)."""
    if isinstance(name, Material):
        return name
    try:
        return MATERIALS[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(MATERIALS))
        raise ConfigError(f"unknown material {name!r}; known materials: {known}") from None


def plank_condition(material: str | None = None, youngs_modulus_pa: float | None = None,
                    thickness_m: float | None = None) -> dict[str, float]:
    """The physical condition of a plank: {"youngs_modulus_pa", "thickness_m"}.

    Either the modulus is given, or it comes from `material` in the table; the thickness is
    the given one if any, else the material's typical one. Every missing or bad input is one
    `UserError` line (the range a model was trained on is its encoder's to check)."""
    entry = None
    if material is not None:
        if material not in PLANK_MATERIALS:
            raise UserError(f"unknown plank material {material!r}; known: "
                            f"{', '.join(PLANK_MATERIALS)} (or give --youngs-modulus-pa and "
                            f"--thickness-m)")
        entry = MATERIALS[material]
    if youngs_modulus_pa is None:
        if entry is None:
            raise UserError("a plank needs --material NAME or --youngs-modulus-pa E")
        youngs_modulus_pa = entry.youngs_modulus_pa
    if thickness_m is None:
        if entry is None:
            raise UserError("--youngs-modulus-pa needs --thickness-m (no material to take a "
                            "typical thickness from)")
        thickness_m = entry.typical_thickness_m
    youngs_modulus_pa, thickness_m = float(youngs_modulus_pa), float(thickness_m)
    if not (youngs_modulus_pa > 0 and youngs_modulus_pa < float("inf")):
        raise UserError(f"youngs_modulus_pa must be a positive number, got {youngs_modulus_pa:g}")
    if not (thickness_m > 0 and thickness_m < float("inf")):
        raise UserError(f"thickness_m must be a positive number, got {thickness_m:g}")
    return {"youngs_modulus_pa": youngs_modulus_pa, "thickness_m": thickness_m}
