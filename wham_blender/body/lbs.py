"""Batched SMPL linear blend skinning in torch (the body model the WHAM network runs).

Kept apart from wham_blender/body/smpl.py (the loaders) so that reading an SMPL file needs no
torch: the Blender side builds armatures and meshes from the loaders alone.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import InputError
from .smpl import (HIP_ROWS, NUM_BETAS, REQUIRED_REGRESSORS, SMPLData, _check_regressor, find_smpl_model,
                   load_regressors, load_smpl)


class BodyModel(nn.Module):
    """Batched SMPL linear-blend skinning on rotation matrices (the smplx ``lbs`` recipe).

    Buffers are not persistent: they come from the SMPL file, never from a checkpoint.
    """

    def __init__(self, data: SMPLData, regressors: dict | None = None, num_betas: int = NUM_BETAS,
                 chunk: int = 128):
        super().__init__()
        regs = dict(data.regressors)
        regs.update(regressors or {})
        n_v = data.num_vertices
        for name, reg in regs.items():
            _check_regressor(name, np.asarray(reg), n_v, "regressor")
        self.num_betas = int(num_betas)
        self.chunk = int(chunk)
        self.num_vertices = n_v

        def buf(name, value, dtype=torch.float32):
            self.register_buffer(name, torch.as_tensor(np.ascontiguousarray(value)).to(dtype), persistent=False)

        shapedirs = data.shapedirs[:, :, :self.num_betas]
        buf("v_template", data.v_template)
        buf("shapedirs", shapedirs)
        buf("posedirs", data.posedirs)
        buf("lbs_weights", data.weights)
        buf("faces", data.faces, torch.int64)
        buf("parents", data.parents, torch.int64)
        # Rest joints are linear in the shape: J = J_regressor·v_template + (J_regressor·shapedirs)·β.
        j_reg = data.J_regressor.astype(np.float64)
        buf("J_template", j_reg @ data.v_template.astype(np.float64))
        buf("J_shapedirs", np.einsum("jv,vcb->jcb", j_reg, shapedirs.astype(np.float64)))
        self.regressor_names = tuple(regs)
        for name, reg in regs.items():
            buf(name, reg)
        support = np.zeros(n_v, dtype=bool)
        for reg in regs.values():
            support |= np.any(np.asarray(reg) != 0, axis=0)
        buf("support", np.nonzero(support)[0], torch.int64)
        self._parents = [int(p) for p in data.parents]

    @property
    def has_wham_regressors(self) -> bool:
        return all(name in self.regressor_names for name in REQUIRED_REGRESSORS)

    def _joint_transforms(self, rotmats: torch.Tensor, joints: torch.Tensor):
        """Forward kinematics. rotmats (N, 24, 3, 3), rest joints (N, 24, 3)
        → posed joints (N, 24, 3), skinning transforms (N, 24, 3, 4) relative to the rest pose."""
        rel = joints.clone()
        rel[:, 1:] -= joints[:, self._parents[1:]]
        rots, trans = [rotmats[:, 0]], [rel[:, 0]]
        for j in range(1, len(self._parents)):
            p = self._parents[j]
            rots.append(rots[p] @ rotmats[:, j])
            trans.append(trans[p] + (rots[p] @ rel[:, j, :, None])[..., 0])
        rot = torch.stack(rots, dim=1)
        posed = torch.stack(trans, dim=1)
        # Skinning maps a rest-pose point x to rot·(x - J_rest) + J_posed.
        offset = posed - (rot @ joints[..., None])[..., 0]
        return posed, torch.cat((rot, offset[..., None]), dim=-1)

    def _skin(self, rotmats, betas, vertex_ids=None):
        """LBS for one chunk: → (posed vertices (N, V', 3) for ``vertex_ids`` or all, posed joints (N, 24, 3))."""
        n = rotmats.shape[0]
        joints = self.J_template + torch.einsum("jcb,nb->njc", self.J_shapedirs, betas)
        posed_joints, transforms = self._joint_transforms(rotmats, joints)
        template, shapedirs, weights = self.v_template, self.shapedirs, self.lbs_weights
        posedirs = self.posedirs
        if vertex_ids is not None:
            template, shapedirs, weights = template[vertex_ids], shapedirs[vertex_ids], weights[vertex_ids]
            cols = (vertex_ids[:, None] * 3 + torch.arange(3, device=vertex_ids.device)).reshape(-1)
            posedirs = posedirs[:, cols]
        eye = torch.eye(3, dtype=rotmats.dtype, device=rotmats.device)
        pose_feature = (rotmats[:, 1:] - eye).reshape(n, -1)
        v_shaped = template + torch.einsum("vcb,nb->nvc", shapedirs, betas)
        v_posed = v_shaped + (pose_feature @ posedirs).view(n, -1, 3)
        per_vertex = (weights @ transforms.reshape(n, -1, 12)).view(n, -1, 3, 4)
        verts = (per_vertex[..., :3] @ v_posed[..., None])[..., 0] + per_vertex[..., 3]
        return verts, posed_joints

    def forward(self, rotmats: torch.Tensor, betas: torch.Tensor, hip_centre: bool = False,
                return_vertices: bool = True) -> dict:
        """rotmats (N, 24, 3, 3), betas (N, ≤10) → dict of (N, …) tensors.

        ``vertices`` (N, V, 3) (only with ``return_vertices``), ``joints`` (N, 24, 3) SMPL joints,
        ``wham_joints`` (N, 31, 3) and ``feet`` (N, 4, 3) when WHAM's regressors are loaded, and
        ``offset`` (N, 3) = midpoint of wham joints 11 and 12 (the hips). With ``hip_centre`` every
        point is translated by -offset (WHAM's convention, spec §4.1). Without ``return_vertices``
        only the vertices the regressors read are skinned (same values, far less work).
        """
        if rotmats.ndim != 4 or rotmats.shape[1:] != (24, 3, 3):
            raise InputError(f"rotmats must be (N, 24, 3, 3), got {tuple(rotmats.shape)}")
        n = rotmats.shape[0]
        betas = betas.reshape(n, -1).to(rotmats.dtype)
        if betas.shape[1] > self.num_betas:
            raise InputError(f"betas have {betas.shape[1]} components, the model has {self.num_betas}")
        if betas.shape[1] < self.num_betas:
            betas = torch.cat((betas, betas.new_zeros(n, self.num_betas - betas.shape[1])), dim=1)
        ids = None if return_vertices or not self.regressor_names else self.support
        out: dict[str, list] = {}
        for start in range(0, n, self.chunk):
            verts, joints = self._skin(rotmats[start:start + self.chunk], betas[start:start + self.chunk], ids)
            parts = {"joints": joints}
            for name in self.regressor_names:
                reg = getattr(self, name)
                if ids is not None:
                    reg = reg[:, ids]
                parts[name] = torch.einsum("jv,nvc->njc", reg, verts)
            if return_vertices:
                parts["vertices"] = verts
            for key, value in parts.items():
                out.setdefault(key, []).append(value)
        res = {key: torch.cat(values, dim=0) for key, values in out.items()}
        if "J_regressor_wham" in res:
            res["wham_joints"] = res.pop("J_regressor_wham")
            res["offset"] = res["wham_joints"][:, list(HIP_ROWS)].mean(dim=1)
        if "J_regressor_feet" in res:
            res["feet"] = res.pop("J_regressor_feet")
        if hip_centre:
            if "offset" not in res:
                raise InputError("hip centring needs J_regressor_wham (load WHAM's regressors)")
            off = res["offset"][:, None]
            for key in ("vertices", "joints", "wham_joints", "feet", *self.regressor_names):
                if key in res:
                    res[key] = res[key] - off
        return res


def load_body_model(folder: str | Path) -> "BodyModel":
    """The neutral SMPL model plus WHAM's regressors from one folder (``dataset/body_models/smpl``
    layout flattened: the model file and the ``J_regressor_*.npy`` files side by side)."""
    folder = Path(folder)
    data = load_smpl(find_smpl_model(folder))
    regressors = {} if all(n in data.regressors for n in REQUIRED_REGRESSORS) else \
        load_regressors(folder, data.num_vertices)
    return BodyModel(data, regressors)
