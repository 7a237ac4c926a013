"""REST: layer rasters in json, npy and png, against hand-placed cells at negative coordinates."""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from fusion_server.api_models import MAX_RASTER_CELLS
from fusion_server.colormap import lut

URL = "/api/v1/missions/m1/layers"
BOX = "-0.3,-0.3,0.3,0.3"  # centres of cells -1 and 0 in x and y


def test_json_raster_follows_the_convention(client: TestClient) -> None:
    r = client.get(f"{URL}/elevation", params={"bbox": BOX})
    assert r.status_code == 200
    body = r.json()
    assert body["origin"] == [-0.25, -0.25]  # outer corner of cell (-1, -1)
    assert body["shape"] == [2, 2] and body["res"] == 0.25
    assert (body["stat"], body["layer"], body["unit"]) == ("mean", "elevation", "m")
    # row 0 = lowest y: data[0][0] is cell (-1, -1), data[1][1] cell (0, 0)
    assert body["data"] == [[1.5, None], [None, 1 / 3]]  # 1/3 at full float64 precision


def test_bbox_edges_select_cells_by_centre(client: TestClient) -> None:
    # xmin exactly on the centre of cell -1 (-0.125) includes it; xmax just short of cell 0's centre excludes it
    body = client.get(f"{URL}/elevation", params={"bbox": "-0.125,-0.125,0.124,0.124"}).json()
    assert body["shape"] == [1, 1] and body["origin"] == [-0.25, -0.25] and body["data"] == [[1.5]]
    empty = client.get(f"{URL}/elevation", params={"bbox": "0.01,0.01,0.02,0.02"}).json()
    assert empty["shape"][0] * empty["shape"][1] == 0


def test_default_bbox_is_the_map_bounds(client: TestClient) -> None:
    body = client.get(f"{URL}/elevation").json()
    assert body["origin"] == [-10.0, -0.25] and body["shape"] == [5, 41]
    data = body["data"]
    assert data[4][0] == -2.0  # cell (-40, 3): row iy - iy0 = 4, column ix - ix0 = 0
    assert data[0][39] == 1.5 and data[1][40] == pytest.approx(1 / 3)


@pytest.mark.parametrize(("stat", "expected"), [("n", 2.0), ("min", 1.25), ("max", 1.75),
                                                 ("std", math.sqrt(0.125))])
def test_stats_of_a_cellstats_layer(client: TestClient, stat: str, expected: float) -> None:
    body = client.get(f"{URL}/elevation", params={"bbox": BOX, "stat": stat}).json()
    assert body["data"][0][0] == pytest.approx(expected)


def test_slip_stats_default_to_rate(client: TestClient) -> None:
    rate = client.get(f"{URL}/slip", params={"bbox": BOX}).json()
    assert rate["stat"] == "rate" and rate["data"] == [[None, 0.25], [None, None]]
    events = client.get(f"{URL}/slip", params={"bbox": BOX, "stat": "events"}).json()
    assert events["data"][0][1] == 1.0


def test_agent_view(client: TestClient) -> None:
    s2 = client.get(f"{URL}/cot", params={"bbox": BOX, "agent": "scout-2"}).json()
    assert s2["agent"] == "scout-2" and s2["data"][0][0] == pytest.approx(0.8)
    s1 = client.get(f"{URL}/cot", params={"bbox": BOX, "agent": "scout-1"}).json()
    assert s1["data"] == [[None, None], [None, None]]
    assert client.get(f"{URL}/cot", params={"agent": "ghost"}).status_code == 404


def test_agent_view_differs_from_the_fused_mean(client: TestClient, builder: Callable[..., Any],
                                               feed: Callable[[list[Any]], Any]) -> None:
    extra = builder("scout-2", epoch=7)
    extra.stats(-1, -1, "elevation", 3.5, n=2)
    feed(extra.deltas())
    fused = client.get(f"{URL}/elevation", params={"bbox": BOX}).json()["data"][0][0]
    own = client.get(f"{URL}/elevation", params={"bbox": BOX, "agent": "scout-1"}).json()["data"][0][0]
    assert (fused, own) == (pytest.approx(2.5), 1.5)


def test_smoothing_fills_near_known_cells_only(client: TestClient) -> None:
    body = client.get(f"{URL}/elevation", params={"bbox": BOX, "smooth": 1.0}).json()
    data = np.array(body["data"], dtype=float)
    assert np.isfinite(data).all()  # each unknown cell has a known cell within 3σ
    assert 1 / 3 < data[0][0] < 1.5  # a weighted mean of its neighbours
    far = client.get(f"{URL}/elevation", params={"bbox": "-5,-0.1,-4,0.1", "smooth": 1.0}).json()
    assert all(v is None for row in far["data"] for v in row)


def test_npy_is_float32_with_nan_unknown(client: TestClient) -> None:
    r = client.get(f"{URL}/elevation", params={"bbox": BOX, "format": "npy"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    arr = np.load(io.BytesIO(r.content), allow_pickle=False)
    assert arr.dtype == np.float32 and arr.shape == (2, 2)
    assert arr[0, 0] == 1.5 and arr[1, 1] == np.float32(1 / 3)  # row 0 = lowest y
    assert np.isnan(arr[0, 1]) and np.isnan(arr[1, 0])
    assert r.headers["X-Raster-Origin"] == "-0.25,-0.25"


def test_png_is_north_up_with_transparent_unknown(client: TestClient) -> None:
    r = client.get(f"{URL}/elevation", params={"bbox": BOX, "format": "png"})
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))
    assert img.shape == (2, 2, 4)
    table = lut("viridis")
    # first image row = highest y: cell (0, 0) holds the minimum 1/3 → low end of the map
    assert img[0, 1].tolist() == table[0].tolist()
    assert img[1, 0].tolist() == table[-1].tolist()  # cell (-1, -1): 1.5, the maximum
    assert img[0, 0, 3] == 0 and img[1, 1, 3] == 0  # unknown cells transparent


def test_png_range_from_vmin_vmax(client: TestClient) -> None:
    r = client.get(f"{URL}/elevation", params={"bbox": BOX, "format": "png", "vmin": 0.0, "vmax": 3.0,
                                                "cmap": "cividis"})
    img = np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))
    table = lut("cividis")
    assert img[1, 0].tolist() == table[round(0.5 * 255)].tolist()
    assert r.headers["X-Colour-Range"] == "0.0,3.0"


@pytest.mark.parametrize(
    ("query", "status", "needle"),
    [
        ("bbox=1,1,0,0", 422, "inverted"),
        ("bbox=0,0,1", 422, "4 numbers"),
        ("bbox=0,0,nan,1", 422, "finite"),
        ("bbox=0,0,inf,1", 422, "finite"),
        ("bbox=a,b,c,d", 422, "numbers"),
        ("bbox=-1e6,-1e6,1e6,1e6", 422, str(MAX_RASTER_CELLS)),
        ("bbox=-1e300,-1e300,1e300,1e300", 422, "within"),
        ("stat=rate", 422, "rate"),
        ("stat=median", 422, "median"),
        ("format=tiff", 422, "format"),
        ("smooth=nan", 422, "smooth"),
        ("smooth=-1", 422, "smooth"),
        ("smooth=1e9", 422, "smooth"),
        ("format=png&vmin=nan", 422, "vmin"),
        ("format=png&vmin=2&vmax=1", 422, "vmin"),
        ("format=png&cmap=jet", 422, "jet"),
        ("format=png&bbox=0.01,0.01,0.02,0.02", 422, "empty"),
    ],
)
def test_bad_raster_requests_get_a_4xx_naming_the_problem(client: TestClient, query: str, status: int,
                                                          needle: str) -> None:
    r = client.get(f"{URL}/elevation?{query}")
    assert r.status_code == status, r.text
    assert needle in r.text


def test_unknown_layer_is_a_404_naming_it(client: TestClient) -> None:
    r = client.get(f"{URL}/roughness")
    assert r.status_code == 404 and "roughness" in r.json()["detail"]
