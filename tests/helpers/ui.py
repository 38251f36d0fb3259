"""Stand-ins for Blender's UI in headless tests: a UILayout that records, a window manager that records.

Panels never draw and modal operators never tick in the bpy module (no window, no event loop), so tests
call ``draw()`` / ``modal()`` on these.
"""

from types import SimpleNamespace


class FakeLayout:
    """Stands in for ``bpy.types.UILayout``: records what a panel draws, checks what it names exists.

    Entries appended to the shared ``log``: ``("label", text, icon)``, ``("prop", name)``,
    ``("operator", idname)``, ``("list", list_id)``; ``props`` (shared too) holds ``(data, name)`` of
    every drawn property. Every property named must exist on its data, every operator id in
    ``bpy.ops`` and every UI list in ``bpy.types``.
    """

    def __init__(self, log, props=None):
        self.log, self.enabled = log, True
        self.props = [] if props is None else props

    def column(self, *_args, **_kw):
        """A sub-layout that records into the same log."""
        return FakeLayout(self.log, self.props)

    row = box = split = column

    def label(self, *, text="", icon="NONE"):
        """Records ``("label", text, icon)``."""
        self.log.append(("label", text, icon))

    def prop(self, data, name, **_kw):
        """Checks ``name`` is a property of ``data``, records ``("prop", name)``."""
        assert name in data.bl_rna.properties, name
        self.log.append(("prop", name))
        self.props.append((data, name))

    def operator(self, idname, **_kw):
        """Checks the operator exists, records ``("operator", idname)``; returns its (empty) properties."""
        import bpy

        mod, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, mod), op), idname
        self.log.append(("operator", idname))
        return SimpleNamespace()

    def template_list(self, list_id, _name, data, propname, active_data, active_propname, **_kw):
        """Checks the list class and both properties exist, records ``("list", list_id)``."""
        import bpy

        assert hasattr(bpy.types, list_id), list_id
        assert hasattr(data, propname) and active_propname in active_data.bl_rna.properties
        self.log.append(("list", list_id))


def fake_panel(log, props=None):
    """An object to pass as a panel's ``self``: its ``layout`` is a :class:`FakeLayout` on ``log``."""
    return SimpleNamespace(layout=FakeLayout(log, props))


class Recorder:
    """Records every method called on it as ``(name, *args)`` in ``calls``.

    Stands in for ``context.window_manager`` and ``context.workspace``; ``event_timer_add`` returns
    ``"timer"``, every other call None.
    """

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        def record(*args, **_kw):
            self.calls.append((name, *args))
            return "timer" if name == "event_timer_add" else None

        return record

    def names(self):
        """The names of the methods called, in order."""
        return [c[0] for c in self.calls]


#: What a modal operator's ``execute`` calls on the window manager when it starts, in order.
MODAL_START = ["progress_begin", "event_timer_add", "modal_handler_add"]
