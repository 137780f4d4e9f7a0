"""The catching-region folder's probability map for the identified twin: the request, the
computation in the worker's function, and the shading."""

from __future__ import annotations

import dataclasses

import numpy as np

from rwp_twin.control.lqr import ControllerConfig
from rwp_twin.dashboard.region_map import (
    CAUGHT,
    DRAFT,
    FINE,
    LOST,
    PROBABILITY_FINE,
    MapRequest,
    render,
)
from rwp_twin.params import Uncertainty, rig
from rwp_twin.region.map import catching_map


def _identified():
    params = rig()
    table = Uncertainty(("a1", "b2"), (params.a1, params.b2), ((0.5, 0.0), (0.0, 0.2)))
    return dataclasses.replace(params, uncertainty=table)


def _request(drawn_from=None) -> MapRequest:
    params = rig()
    config = ControllerConfig.from_params(params, dt=1e-3)
    return MapRequest(params, config, "true", 1000.0, 0.0, 0.3, 2.0, 500.0, drawn_from)


def test_the_probability_request_draws_plants_and_keeps_the_models_map(monkeypatch):
    from rwp_twin.dashboard import region_map

    monkeypatch.setattr(region_map, "PLANTS", 3)  # the folder's 32 cost 33 maps: 3 show it
    plain, drawn = _request(), _request(_identified())
    assert plain != drawn  # ticking the box asks for a new map
    assert plain.grids() == (DRAFT, FINE) and drawn.grids() == (DRAFT, PROBABILITY_FINE)
    result = drawn.compute(4)
    assert result.plants == 3 and result.probability is not None
    assert result.probability.shape == result.caught.shape == (4, 4)
    own = plain.compute(4)
    np.testing.assert_array_equal(result.caught, own.caught)  # the model's own cells
    assert ((result.probability >= 0) & (result.probability <= 1)).all()


def test_the_picture_shades_each_cell_by_its_probability():
    base = catching_map(rig(), np.linspace(-0.3, 0.3, 3), np.linspace(-2.0, 2.0, 3),
                        estimator="true", horizon=2.0)
    probability = np.array([[0.0, 0.5, 1.0]] * 3)
    image = render(dataclasses.replace(base, probability=probability, plants=2), pixels=60)
    # Row 5 from the top (off the axes and the slab where it is absent), one column per cell.
    row = image[5]
    assert tuple(row[5]) == tuple(LOST)
    assert tuple(row[55]) == tuple(CAUGHT)
    middle = np.round(LOST + 0.5 * (CAUGHT.astype(float) - LOST)).astype(np.uint8)
    assert tuple(row[25]) == tuple(middle) or tuple(row[35]) == tuple(middle)
