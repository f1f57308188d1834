"""Import of legacy climate-computer CSV exports (``canopy ingest --csv``).

``parse`` reads an export's dialect, numbers and local times; ``mapping`` reads the mapping file
(MAP.toml) and suggests one from the headers; ``convert`` turns the exports into one Canopy
telemetry MCAP file and runs it through the normal ingest pipeline. ``docs/ingest.md``, "Legacy
controller exports".
"""

from .convert import ImportResult, convert, import_csv, write_mcap
from .errors import LegacyCsvError, MappingError
from .mapping import load_catalogue, load_mapping, suggest_map

__all__ = ["ImportResult", "LegacyCsvError", "MappingError", "convert", "import_csv", "load_catalogue",
           "load_mapping", "suggest_map", "write_mcap"]
