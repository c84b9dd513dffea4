"""Write the field reference, docs/fields.md, from the scenario's declarations.

.venv/bin/python scripts/field_reference.py
"""

from pathlib import Path

from dualctrl_sim.field_reference import field_reference

if __name__ == "__main__":
    path = Path(__file__).resolve().parents[1] / "docs" / "fields.md"
    path.write_text(field_reference())
    print(f"wrote {path}")
