"""Re-export of :mod:`dopcbf_gym.io` (its former home; new code imports ``dopcbf_gym.io``)."""

from dopcbf_gym.io import (  # noqa: F401
    append_jsonl,
    atomic_save,
    atomic_save_figure,
    atomic_write_csv,
    atomic_write_json,
    atomic_write_text,
    atomic_write_timeseries_csv,
    check_markers,
    fingerprint,
    jsonable,
    prepare_out,
    prepare_out_file,
    read_jsonl,
    removed_on_error,
    replace_between_markers,
)
