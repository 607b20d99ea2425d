"""Isotropic linear-elastic materials, each number with its source.

Values are representative mid-range figures; real boards vary by grade and moisture, which is
why a custom `Material(...)` is as good as a registered one everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass

from defonet.errors import ConfigError


@dataclass(frozen=True)
class Material:
    name: str
    youngs_modulus_pa: float
    poisson_ratio: float
    density_kg_m3: float
    source: str = ""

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
                "source": self.source}

    @classmethod
    def from_dict(cls, data: dict) -> Material:
        try:
            return cls(str(data["name"]), float(data["youngs_modulus_pa"]),
                       float(data["poisson_ratio"]), float(data["density_kg_m3"]),
                       str(data.get("source", "")))
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"material definition is malformed: {exc!r}") from None


MATERIALS: dict[str, Material] = {
    m.name: m
    for m in (
        Material("aluminium", 69e9, 0.33, 2700.0,
                 "6061-T6 aluminium alloy: ASM Aerospace Specification Metals data sheet "
                 "(E = 68.9 GPa, nu = 0.33, 2.70 g/cm3)"),
        Material("plywood", 5.8e9, 0.30, 550.0,
                 "thin softwood/poplar plywood, effective bending modulus along the face grain "
                 "4-9 GPa (USDA Wood Handbook FPL-GTR-282, ch. 11); 5.8 GPa chosen so a 6 mm, "
                 "0.3 m wide board on a 0.6 m span sags ~1.6 cm under 111 N at mid-span; nu ~0.3 isotropic "
                 "approximation; density 500-600 kg/m3"),
        Material("solid_wood", 11e9, 0.35, 600.0,
                 "clear softwood (e.g. Douglas fir/pine) along the grain, E_L 9-13 GPa "
                 "(USDA Wood Handbook FPL-GTR-282, table 5-3a); nu_LR ~0.35"),
        Material("steel", 200e9, 0.30, 7850.0,
                 "structural carbon steel (EN 1993-1-1 §3.2.6: E = 210 GPa design value; "
                 "200 GPa typical), nu = 0.3, 7850 kg/m3"),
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


def get_material(name: str | Material) -> Material:
    """The registered material called `name` (a `Material` passes through unchanged)."""
    if isinstance(name, Material):
        return name
    try:
        return MATERIALS[name]
    except (KeyError, TypeError):
        known = ", ".join(sorted(MATERIALS))
        raise ConfigError(f"unknown material {name!r}; known materials: {known}") from None
