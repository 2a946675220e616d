"""Results as an xarray Dataset, netCDF and CSV (pipeline.study.export, `pipeline export`).

The tables here are synthetic (grid values from the config, features made up), so
nothing is simulated: the export is about placing, naming and describing values."""

from __future__ import annotations

import importlib.util

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from pipeline.cli import main
from pipeline.study.config import config_from_dict
from pipeline.study.export import (
    MISSING_CODE,
    decode_flags,
    export_results,
    flag_table,
    netcdf_engine,
    to_xarray,
    write_netcdf,
)
from pipeline.study.grid import grid_values
from pipeline.study.store import OutputPathError, columns_for, to_frame, write_results


def synthetic(tmp_path, grid=None):
    """(frame, config) of a 3 x 2 lam-mu grid whose mu axis has a value that is not
    exact in binary (0.15) and a chosen label per point (or of another ``grid``)."""
    config = config_from_dict(
        {
            "study": "synthetic",
            "grid": grid or {"lam": {"start": 1.0, "stop": 2.0, "num": 3}, "mu": {"values": [0.05, 0.15]}},
            "parameters": {"kappa": 2.0},
            "output": str(tmp_path / "synthetic.parquet"),
        }
    )
    model = config.model.resolve()
    values = grid_values(config)
    n = config.n_points
    columns = dict(values)
    labels = np.array(["stable", "limit_cycle", "flutter", "stable", "neutral", "stable"] * n, dtype=object)[:n]
    for name, (dtype, _, _) in columns_for(model).items():
        if name in columns:
            continue
        if dtype == "float64":
            columns[name] = np.arange(n, dtype=float) + 0.5
            if name == "envelope_spread":  # a fraction (ranges.RULES)
                columns[name] /= n
        elif dtype == "int64":
            columns[name] = np.arange(n, dtype=np.int64) * 3
        elif dtype == "bool":
            columns[name] = np.arange(n) % 2 == 0
    columns.update(label=labels, linear_label=np.full(n, "stable", dtype=object))
    columns.update(model=np.full(n, "cubic", dtype=object), cycle_status=np.full(n, "not_shot", dtype=object))
    return to_frame(columns, model), config


def test_the_dataset_is_the_grid_with_units_and_coded_labels(tmp_path):
    frame, config = synthetic(tmp_path)
    ds = to_xarray(frame, config)
    assert tuple(ds.sizes) == ("lam", "mu") and dict(ds.sizes) == {"lam": 3, "mu": 2}
    assert ds["lam"].values.tolist() == list(config.axes[0].values)
    assert ds["mu"].values.tolist() == [0.05, 0.15]
    # Coordinates are exactly the table's values: the obvious selection works in both.
    row = frame[(frame.mu == 0.15) & (frame.lam == 1.5)]
    assert ds["growth_rate"].sel(mu=0.15, lam=1.5).item() == row["growth_rate"].item()
    schema = columns_for(config.model.resolve())
    for name in ("growth_rate", "period", "amplitude_q1", "lam"):
        assert ds[name].attrs["units"] == (schema[name][1] or "1")  # CF: dimensionless is "1"
        assert ds[name].attrs["description"] == schema[name][2]
    assert "units" not in ds["label"].attrs
    # Fixed values are 0-d; every other column is a variable over the grid.
    assert ds["kappa"].ndim == 0 and ds["kappa"].item() == 2.0
    assert set(frame.columns) - {"lam", "mu"} == set(ds.data_vars)
    label = ds["label"]
    assert label.dtype == np.int8 and "missing_value" not in label.attrs
    meanings = label.attrs["flag_meanings"].split()
    assert meanings == list(frame["label"].cat.categories)
    assert list(label.attrs["flag_values"]) == list(range(len(meanings)))
    # C order: point = i_lam * 2 + i_mu.
    np.testing.assert_array_equal(decode_flags(label).values.ravel(), frame["label"].astype(str).to_numpy())
    assert flag_table(ds)["label"][0] == meanings[0]
    assert ds.attrs["model"] == "ziegler-cubic" and "grid:" in ds.attrs["config"]


def test_a_table_with_missing_points_leaves_holes(tmp_path):
    frame, config = synthetic(tmp_path)
    ds = to_xarray(frame[frame.point != 3].reset_index(drop=True), config)
    hole = {"lam": 1.5, "mu": 0.15}  # point 3 = (1, 1)
    assert np.isnan(ds["growth_rate"].sel(hole).item()) and np.isnan(ds["crossings"].sel(hole).item())
    assert ds["label"].sel(hole).item() == MISSING_CODE and ds["label"].attrs["missing_value"] == MISSING_CODE
    assert pd.isna(decode_flags(ds["label"]).sel(hole).item())
    assert ds["growth_rate"].sel(lam=1.0, mu=0.05).item() == 0.5


@pytest.mark.parametrize("engine", ["netcdf4", "scipy"])
def test_netcdf_round_trip(engine, tmp_path):
    if importlib.util.find_spec({"netcdf4": "netCDF4", "scipy": "scipy"}[engine]) is None:
        pytest.skip(f"{engine} not installed")
    frame, config = synthetic(tmp_path)
    ds = to_xarray(frame, config)
    path = write_netcdf(ds, tmp_path / "s.nc", engine)
    back = xr.load_dataset(path)
    assert [p.name for p in tmp_path.iterdir()] == ["s.nc"]  # no temporary file left
    np.testing.assert_array_equal(back["label"].values, ds["label"].values)
    np.testing.assert_array_equal(back["growth_rate"].values, ds["growth_rate"].values)
    assert back["mu"].values.tolist() == [0.05, 0.15]
    assert back["growth_rate"].attrs["units"] == "1/s"
    assert back["label"].attrs["flag_meanings"] == ds["label"].attrs["flag_meanings"]
    assert netcdf_engine() in ("netcdf4", "h5netcdf", "scipy")


def test_export_command_writes_netcdf_and_csv(tmp_path, capsys):
    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    assert main(["export", str(results), "--to", "netcdf"]) == 0
    assert xr.load_dataset(tmp_path / "synthetic.nc")["label"].dtype == np.int8
    out = tmp_path / "sub" / "table.csv"
    assert main(["export", str(results), "--to", "csv", "--out", str(out)]) == 0
    table = pd.read_csv(out)
    assert list(table.columns) == list(frame.columns)
    assert table["mu"].tolist() == frame["mu"].tolist() and table["label"].tolist() == list(frame["label"])
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "out, needle", [("{dir}/keep.nc", "not an earlier netcdf export"), ("{dir}/x.csv", "must end in .nc"),
                    ("{results}", "must end in .nc"), ("{dir}", "must end in .nc")],
)  # fmt: skip
def test_export_checks_its_output_before_any_work(out, needle, tmp_path, capsys):
    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    sentinel = tmp_path / "keep.nc"
    sentinel.write_text("not netcdf")
    target = out.format(dir=tmp_path, results=results)
    with pytest.raises(OutputPathError, match=needle):
        export_results(results, "netcdf", target)
    assert main(["export", str(results), "--to", "netcdf", "--out", target]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert sentinel.read_text() == "not netcdf"


def test_export_of_what_is_not_a_results_file_is_one_line(tmp_path, capsys):
    plain = tmp_path / "plain.parquet"
    pd.DataFrame({"a": [1.0]}).to_parquet(plain)
    for path in (plain, tmp_path / "missing.parquet"):
        assert main(["export", str(path), "--to", "csv"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("pipeline export: error:") and err.count("\n") == 1
    assert main(["export", str(plain), "--to", "xlsx"]) == 2  # not a format
    assert not (tmp_path / "plain.csv").exists()


# ------------------------------------------------------------ issue 14: trust nothing, basins too
def basins_file(tmp_path, name="b.parquet"):
    """A basins table of a 3-cell lam axis with K = 4 made-up label counts per cell,
    written by basins.write_basins (nothing simulated)."""
    from pipeline.study import basins

    config = config_from_dict(
        {
            "study": "tinyb",
            "grid": {"lam": {"values": [1.0, 2.0, 4.0]}},
            "parameters": {"mu": 0.5},
            "basins": {"samples": 4, "seed": 1, "box": {"q1_0": [-0.1, 0.1]}},
            "output": str(tmp_path / name),
        }
    )
    counts = np.zeros((3, len(basins.LABELS)), dtype=np.int64)
    stable, cycle = basins.LABELS.index("stable"), basins.LABELS.index("limit_cycle")
    counts[:, stable], counts[:, cycle] = [4, 3, 0], [0, 1, 4]
    columns = {"lam": np.array([1.0, 2.0, 4.0]), "point": np.arange(3), "samples": np.full(3, 4)}
    columns.update(basins.fractions(counts, 4))
    return basins.write_basins(pd.DataFrame(columns), tmp_path / name, config, config.basins)


def test_a_basins_table_exports_as_fractions_over_its_grid(tmp_path, capsys):
    from pipeline.study.basins_file import read_basins_table

    path = basins_file(tmp_path)
    assert read_basins_table(path).label_counts()["limit_cycle"] == 5
    assert main(["export", str(path), "--to", "csv"]) == 0
    table = pd.read_csv(tmp_path / "b.csv")
    assert table["fraction_stable"].tolist() == [1.0, 0.75, 0.0] and table["lam"].tolist() == [1.0, 2.0, 4.0]
    if importlib.util.find_spec("scipy") is None:
        return
    export_results(path, "netcdf", tmp_path / "b.nc", engine="scipy")
    ds = xr.load_dataset(tmp_path / "b.nc")
    assert ds["fraction_limit_cycle"].sel(lam=2.0).item() == 0.25 and ds["samples"].dims == ("lam",)
    assert ds["stderr_stable"].sel(lam=2.0).item() == pytest.approx(np.sqrt(0.75 * 0.25 / 4))
    assert ds.attrs["kind"] == "basins" and ds["fraction_stable"].attrs["units"] == "1"
    capsys.readouterr()


def test_a_basins_table_whose_rows_disagree_is_refused(tmp_path, capsys):
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = basins_file(tmp_path)
    table = pq.read_table(path)
    column = table.schema.get_field_index("fraction_stable")
    bad = table.set_column(column, "fraction_stable", pa.array([1.0, 0.7, 0.0]))
    pq.write_table(bad.replace_schema_metadata(table.schema.metadata), path)
    assert main(["export", str(path), "--to", "csv"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and "fraction_stable = 0.7" in err
    assert not (tmp_path / "b.csv").exists()


@pytest.mark.parametrize("fmt", ["csv", "netcdf"])
def test_export_of_a_table_off_its_grid_is_one_line_not_a_traceback(fmt, tmp_path, capsys):
    """A point index off the grid (it was a traceback, exit 1) and a row count that is
    not the grid's: one line naming the file, exit 2, nothing written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    table = pq.read_table(results)
    index = table.schema.get_field_index("point")
    for edit, phrase in (
        (table.set_column(index, table.schema.field(index), pa.array([0, 1, 2, 3, 4, 60])), "has point 60, outside"),
        (table.slice(0, 4), "4 rows, but its stored config's grid (lam 3 x mu 2) has 6 points"),
    ):
        pq.write_table(edit.replace_schema_metadata(table.schema.metadata), results)
        assert main(["export", str(results), "--to", fmt]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and str(results) in err and phrase in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthetic.parquet"]


def test_to_xarray_refuses_rows_off_the_grid_but_keeps_holes(tmp_path):
    frame, config = synthetic(tmp_path)
    moved = frame.copy()
    moved.loc[2, "mu"] = 0.2
    with pytest.raises(ValueError, match=r"row 2 \(point 2\) has mu = 0.2"):
        to_xarray(moved, config)
    with pytest.raises(ValueError, match="leave the grid"):
        to_xarray(frame.assign(point=frame.point + 1), config)
    assert to_xarray(frame.iloc[[0, 5]], config)["growth_rate"].isnull().sum().item() == 4


def test_csv_export_replaces_only_its_own_earlier_export(tmp_path, capsys):
    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    foreign = tmp_path / "notes.csv"
    foreign.write_text("name,value\nkeep,1\n")
    assert main(["export", str(results), "--to", "csv", "--out", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not an earlier csv export of this pipeline" in err and "--force" in err
    assert foreign.read_text() == "name,value\nkeep,1\n"
    ours = tmp_path / "ours.csv"
    assert main(["export", str(results), "--to", "csv", "--out", str(ours)]) == 0
    assert main(["export", str(results), "--to", "csv", "--out", str(ours)]) == 0  # our own: replaced
    assert main(["export", str(results), "--to", "csv", "--out", str(foreign), "--force"]) == 0
    assert pd.read_csv(foreign)["label"].tolist() == list(frame["label"])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    capsys.readouterr()


def test_netcdf_export_replaces_only_its_own_earlier_export(tmp_path, capsys):
    if importlib.util.find_spec("scipy") is None:
        pytest.skip("scipy not installed")
    frame, config = synthetic(tmp_path)
    results = write_results(frame, config.output, config.to_dict())
    foreign = tmp_path / "climate.nc"
    xr.Dataset({"t": ("x", np.arange(3.0))}).to_netcdf(foreign, engine="scipy")
    before = foreign.read_bytes()
    with pytest.raises(OutputPathError, match="not an earlier netcdf export of this pipeline"):
        export_results(results, "netcdf", foreign, engine="scipy")
    assert foreign.read_bytes() == before
    ours = export_results(results, "netcdf", tmp_path / "ours.nc", engine="scipy")
    assert export_results(results, "netcdf", ours, engine="scipy") == ours  # our own: replaced
    export_results(results, "netcdf", foreign, engine="scipy", force=True)
    assert "label" in xr.load_dataset(foreign)


def test_decode_flags_is_documented_with_its_signature():
    doc = decode_flags.__doc__
    assert "decode_flags(variable: xarray.DataArray) -> xarray.DataArray" in doc
    assert "flag_values" in doc and "flag_meanings" in doc and "None" in doc
