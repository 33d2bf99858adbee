"""One local frame for everyone: WGS84 ↔ east-north-up around the scenario's origin,
checked against published reference coordinates."""

import numpy as np
import pytest

from chaoslink.wire import Site, from_global, to_global

# MathWorks' geodetic2enu / enu2lla documentation example (WGS84): the Matterhorn seen
# from Zermatt, Switzerland, is (xEast, yNorth, zUp) = (-7134.8, -4556.3, 2852.4) m
ZERMATT = (46.017, 7.750, 1673.0)
MATTERHORN = (45.976, 7.658, 4531.0)
MATTERHORN_ENU = (-7134.8, -4556.3, 2852.4)


def _fields(lat, lon, alt):
    return (np.array([round(lat * 1e7)]), np.array([round(lon * 1e7)]),
            np.array([round(alt * 1e3)]))


def test_global_position_to_the_local_frame_matches_the_published_example():
    (east, north), = from_global(*_fields(*MATTERHORN), Site(origin=ZERMATT))
    assert east == pytest.approx(MATTERHORN_ENU[0], abs=0.06)  # published to 0.1 m
    assert north == pytest.approx(MATTERHORN_ENU[1], abs=0.06)


def test_the_local_frame_to_global_position_matches_the_published_example():
    site = Site(origin=ZERMATT, altitude=MATTERHORN_ENU[2])
    lat, lon, alt = to_global(np.array([MATTERHORN_ENU[:2]]), site)
    assert lat[0] / 1e7 == pytest.approx(MATTERHORN[0], abs=2e-6)  # 0.1 m ≈ 1.3e-6 deg
    assert lon[0] / 1e7 == pytest.approx(MATTERHORN[1], abs=2e-6)
    assert alt[0] / 1e3 == pytest.approx(MATTERHORN[2], abs=0.1)


def test_a_thousandth_of_a_degree_of_longitude_on_the_equator_is_111_3195_m():
    """WGS84's equatorial radius a = 6378137 m: east = a sin(0.001°) on the tangent plane."""
    (east, north), = from_global(*_fields(0.0, 0.001, 0.0), Site(origin=(0.0, 0.0, 0.0)))
    assert east == pytest.approx(6378137.0 * np.sin(np.radians(0.001)), abs=0.01)
    assert abs(north) < 0.01


@pytest.mark.parametrize("origin", [ZERMATT, (35.0842, -106.6504, 1500.0), (-33.9, 151.2, 5.0)])
def test_workspace_positions_survive_the_wire_to_within_its_resolution(origin):
    """GLOBAL_POSITION_INT carries 1e-7 degree (about 1 cm): what the medium gets back."""
    site = Site(origin=origin)
    p = np.array([[0.0, 0.0], [100.0, 0.0], [0.0, 100.0], [-250.5, 731.25]])
    back = from_global(*to_global(p, site), site)
    assert np.max(np.abs(back - p)) < 0.015
    assert np.abs(back[0]).max() < 0.015  # the origin is the workspace's (0, 0)


def _with_site(site_table: str):
    from chaoslink.scenario import loads

    return loads(f"""version = 1
name = "sited"
[agents]
positions = [[0, 0], [5, 0]]
[site]
{site_table}
""")


def test_a_scenario_maps_its_workspace_onto_a_site_with_heading_and_scale():
    sc = _with_site("origin = [46.017, 7.750, 1673.0]\nheading = 0\nscale = 2")
    assert sc.site == Site(origin=(46.017, 7.750, 1673.0), heading=0.0, scale=2.0)
    lat, lon, _ = to_global(np.array([[10.0, 0.0], [0.0, 10.0]]), sc.site)
    # y points north here: 10 units = 20 m north; z points west
    assert (lat[0] - round(46.017e7)) * 1e-7 * 111_132 == pytest.approx(20.0, abs=0.05)
    assert abs(lon[0] - round(7.750e7)) <= 1
    assert (lon[1] - round(7.750e7)) * 1e-7 * 111_320 * np.cos(np.radians(46.017)) == \
        pytest.approx(-20.0, abs=0.1)


@pytest.mark.parametrize("table, key", [("scale = -1", "site.scale"), ("heading = nan", "site.heading"),
                                        ("origin = [95, 0, 0]", "site.origin"), ("spin = 3", "site.spin")])
def test_a_bad_site_names_its_key(table, key):
    from chaoslink.errors import ScenarioError

    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        _with_site(table)
