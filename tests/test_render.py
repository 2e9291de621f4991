"""Off-screen renders are not blank and look where they should; colour transfer; galleries; matplotlib plots."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import trimesh  # noqa: E402

from ifmatch.viz import plots, render  # noqa: E402
from ifmatch.errors import InputError  # noqa: E402

WHITE = 255


@pytest.fixture(scope="module")
def ellipsoid():
    m = trimesh.creation.icosphere(3)
    return m.vertices * np.array([0.3, 0.9, 0.15]) + np.array([0.0, 1.0, 0.0]), np.asarray(m.faces)


def _foreground(img):
    return np.any(img < 245, axis=2)


def test_render_mesh_not_blank_and_saved(tmp_path, ellipsoid):
    V, F = ellipsoid
    img = render.render_shape((V, F), path=tmp_path / "m.png", window_size=(200, 300))
    assert img.shape == (300, 200, 3) and img.dtype == np.uint8
    fg = _foreground(img)
    assert 0.05 < fg.mean() < 0.9 and img.std() > 10
    back = mpimg.imread(tmp_path / "m.png")
    assert back.shape[:2] == (300, 200)


def test_render_camera_directions(ellipsoid):
    V, F = ellipsoid  # 0.3 wide in x, 0.15 deep in z
    front = _foreground(render.render_shape((V, F), camera="front", window_size=(200, 200)))
    side = _foreground(render.render_shape((V, F), camera="left", window_size=(200, 200)))
    # reset_camera fits the same bounding sphere in both, so widths compare directly
    assert front.any(axis=0).sum() > 1.5 * side.any(axis=0).sum()
    with pytest.raises(InputError):
        render.render_shape((V, F), camera="sideways")


def test_render_cloud_colours(ellipsoid):
    V, _ = ellipsoid
    red = np.tile([1.0, 0.0, 0.0], (len(V), 1))
    img = render.render_shape(V, red, window_size=(160, 240)).astype(int)
    fg = _foreground(img.astype(np.uint8))
    assert fg.mean() > 0.02
    reddish = (img[..., 0] > img[..., 1] + 60) & (img[..., 0] > img[..., 2] + 60)
    assert reddish[fg].mean() > 0.5
    scal = render.render_shape(V, V[:, 1], window_size=(160, 240))  # scalars through a colormap
    assert scal.std() > 10
    with pytest.raises(InputError):
        render.render_shape(V, np.zeros((3, 3)))


def test_colour_helpers():
    P = np.array([[0.0, 0, 0], [1, 2, 4], [0.5, 1, 2]])
    C = render.coordinate_colours(P)
    assert np.allclose(C, [[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5]])
    S = render.transfer_colours(np.array([1, -1, 2]), C)
    assert np.allclose(S, [[1, 1, 1], [0, 0, 0], [0.5, 0.5, 0.5]])
    with pytest.raises(InputError):
        render.transfer_colours(np.array([3]), C)
    with pytest.raises(InputError):
        render.transfer_colours(np.array([0, 1]), C, n_source=3)


def test_colour_transfer_identity_and_outliers(tmp_path, ellipsoid):
    V, F = ellipsoid
    img = render.render_pair_colour_transfer(V, F, V, F, np.arange(len(V)), tmp_path / "pair.png",
                                             window_size=(120, 180))
    assert img.shape == (180, 240, 3) and (tmp_path / "pair.png").exists()
    left, right = img[:, :120].astype(int), img[:, 120:].astype(int)
    assert np.abs(left - right).mean() < 2.0  # identity map: the source looks like the target
    assert right.std() > 10
    P = V[::3]
    dark = render.render_pair_colour_transfer(P, None, V, F, -np.ones(len(P), dtype=int), window_size=(120, 180))
    lfg = _foreground(dark[:, :120])
    assert lfg.mean() > 0.02 and dark[:, :120][lfg].mean() < 60  # unmatched points drawn black
    with pytest.raises(InputError):
        render.render_pair_colour_transfer(V, F, V, F, np.arange(5))


def test_gallery_of_variants_small_mesh(tmp_path, ellipsoid):
    V, F = ellipsoid
    amounts = {
        "remeshed": {"target_vertices": 300}, "density": {"n_points": 600}, "noisy_cloud": {"n_points": 600},
        "dense_noisy_cloud": {"n_points": 2000}, "clutter": {"n_points": 600}, "clutter_20": {"n_points": 600},
        "outliers": {"n_points": 800}, "outliers_noise": {"n_points": 800}, "depth_scan": {"image_size": (80, 60)},
    }
    out = tmp_path / "gallery.png"
    fig = render.gallery_of_variants(V, F, out, seed=0, amounts=amounts, ncols=4, window_size=(100, 150))
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    plt.close(fig)
    assert len(titles) == 1 + len(render_variants())
    assert titles[0] == "clean" and any(t.startswith("clutter (600 pts)") for t in titles)
    img = mpimg.imread(out)
    assert img.shape[0] > 3 * 150 and img.shape[1] >= 4 * 100
    assert img[..., :3].std() > 0.05


def render_variants():
    from ifmatch.data.corrupt import VARIANTS

    return VARIANTS


def test_render_gallery_errors():
    with pytest.raises(InputError):
        render.render_gallery([], None)
    with pytest.raises(InputError):
        render.render_gallery([("a", np.zeros((3, 3)))], None)


def test_plot_loss_curves_rows_and_dict():
    rows = [{"step": i * 10, "total": 1.0 / (i + 1), "sdf": 0.5 / (i + 1), "note": "x"} for i in range(5)]
    fig, ax = plots.plot_loss_curves(rows)
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == ["total", "sdf"]
    assert np.allclose(ax.get_lines()[0].get_xdata(), [0, 10, 20, 30, 40])
    assert ax.get_yscale() == "log"
    plt.close(fig)
    fig, ax = plt.subplots()
    f2, a2 = plots.plot_loss_curves({"surf": [3, 2, 1]}, ax=ax, logy=False)
    assert a2 is ax and f2 is fig and len(ax.get_lines()) == 1
    plt.close(fig)
    with pytest.raises(InputError):
        plots.plot_loss_curves(rows, terms=["nope"])


def test_plot_accuracy_and_sweep():
    t = np.linspace(0, 0.2, 11)
    fig, ax = plots.plot_accuracy_curves({"ours": (t, np.clip(t * 8, 0, 1)), "nn": (t, t * 2)})
    assert len(ax.get_lines()) == 2 and ax.get_ylim() == (0, 100)
    assert np.isclose(ax.get_lines()[0].get_ydata()[-1], 100)
    plt.close(fig)
    with pytest.raises(InputError):
        plots.plot_accuracy_curves({"bad": (t, t * 10)})
    fig, ax = plots.plot_sweep([0.1, 0.2, 0.3], {"a": [1, 2, np.nan], "b": [2, 3, 4]}, xlabel="clutter", ylabel="err")
    assert ax.get_xlabel() == "clutter" and len(ax.get_lines()) == 2
    plt.close(fig)
    with pytest.raises(InputError):
        plots.plot_sweep([1, 2], {"a": [1]})


def test_one_colour_per_method_across_figures():
    t = np.linspace(0, 0.2, 11)
    f = np.clip(t * 5, 0, 1)
    # ZoomOut runs on meshes only: with the default colour cycle Euclidean NN took ZoomOut's colour on clouds
    fig1, ax1 = plots.plot_accuracy_curves({"ifmatch": (t, f), "zoomout": (t, f), "euclidean": (t, f)})
    fig2, ax2 = plots.plot_accuracy_curves({"ifmatch": (t, f), "euclidean": (t, f)})
    fig3, ax3 = plots.plot_sweep([1, 2], {"euclidean": [3, 4], "surface_only": [1, 2], "ifmatch": [1, 1]})
    colours = {}
    for ax in (ax1, ax2, ax3):
        for line in ax.get_lines():
            colours.setdefault(line.get_label(), set()).add(matplotlib.colors.to_hex(line.get_color()))
    assert all(len(c) == 1 for c in colours.values()), colours
    assert len({c.pop() for c in colours.values()}) == 4  # four methods, four colours
    for fig in (fig1, fig2, fig3):
        plt.close(fig)
    assert plots.method_colour("ifmatch (quick stand-in)") == plots.method_colour("ifmatch")
    assert plots.method_colour("euclidean_nn") == plots.method_colour("euclidean")
    other = plots.method_colour("ifmatch, paper weights")
    assert other == plots.method_colour("ifmatch, paper weights") and other in plots.OTHER_COLOURS
    assert not set(plots.OTHER_COLOURS) & set(plots.METHOD_COLOURS.values())


def test_plot_sdf_slice_sphere():
    def sphere(P):
        return np.linalg.norm(P, axis=1) - 0.5

    grid, extent, labels = plots.sdf_slice_grid(sphere, axis="y", resolution=65)
    assert grid.shape == (65, 65) and labels == ("x", "z") and extent == (-1.0, 1.0, -1.0, 1.0)
    assert grid[32, 32] == pytest.approx(-0.5) and grid[0, 0] == pytest.approx(np.sqrt(2) - 0.5)
    fig, ax = plots.plot_sdf_slice(sphere, axis="y", resolution=65)
    assert len(ax.images) == 1 and ax.get_title() == "y = 0"
    plt.close(fig)
    fig, ax = plots.plot_sdf_slice(grid, colorbar=False)
    plt.close(fig)
    with pytest.raises(InputError):
        plots.plot_sdf_slice(np.array([1.0, 2.0]))
    with pytest.raises(InputError):
        plots.sdf_slice_grid(sphere, axis="w")
