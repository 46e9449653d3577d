/* The extension module graspalign._ckernels: the kernels of every module file of this directory in one
 * namespace (their names are unique). graspalign._native loads it and dispatches to it. */
#include "kernels.h"

static struct PyModuleDef moddef = {
    .m_base = PyModuleDef_HEAD_INIT, .m_name = "_ckernels",
    .m_doc = "Optional compiled kernels of graspalign (bit-identical to the numpy reference paths).", .m_size = -1};

PyMODINIT_FUNC PyInit__ckernels(void)
{
    PyObject *m = PyModule_Create(&moddef);
    if (m == NULL)
        return NULL;
    PyMethodDef *tables[] = {graspalign_depthprep_methods, graspalign_linalg_methods, graspalign_target_methods,
                             graspalign_surface_methods, graspalign_contour_methods, graspalign_planes_methods,
                             graspalign_realign_methods, graspalign_collision_methods, graspalign_robot_methods,
                             graspalign_tbeam_methods};
    for (size_t i = 0; i < sizeof tables / sizeof tables[0]; i++)
        if (PyModule_AddFunctions(m, tables[i]) < 0) {
            Py_DECREF(m);
            return NULL;
        }
    return m;
}
