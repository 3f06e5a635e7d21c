// assimp_probe: import a file with assimp (the library a typical engine pipeline uses) and dump the
// scene it builds, so the Python tests can check what such a pipeline draws.
//
//   assimp_probe INPUT OUT_PREFIX [--flags N]
//
// Writes OUT_PREFIX.json (structure) and OUT_PREFIX.bin (big arrays, little-endian; the JSON refers
// to them as {"@": [byte_offset, count, "f4"|"f8"|"u4"], "shape": [...]}).
// Post-processing defaults to aiProcess_Triangulate only: it is what every engine asks for and it
// neither welds, reorders nor drops vertices, so vertex i of a mesh stays the file's vertex i
// (glTF) or polygon-vertex i (FBX). --flags replaces it with a raw aiPostProcessSteps bit mask.
// When assimp refuses the file, its error message is printed verbatim on stderr as
// "ASSIMP_ERROR: <message>" and also stored in OUT_PREFIX.json as {"error": ...}; exit code 2.
#include <assimp/Importer.hpp>
#include <assimp/config.h>
#include <assimp/postprocess.h>
#include <assimp/scene.h>
#include <assimp/version.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace {

std::string esc(const std::string &s) {
    std::string o = "\"";
    for (unsigned char c : s) {
        switch (c) {
        case '"': o += "\\\""; break;
        case '\\': o += "\\\\"; break;
        case '\n': o += "\\n"; break;
        case '\r': o += "\\r"; break;
        case '\t': o += "\\t"; break;
        default:
            if (c < 0x20) {
                char b[8];
                std::snprintf(b, sizeof b, "\\u%04x", c);
                o += b;
            } else {
                o += static_cast<char>(c);
            }
        }
    }
    return o + "\"";
}

std::string num(double v) {
    if (v != v) return "null";  // JSON has no NaN
    char b[40];
    std::snprintf(b, sizeof b, "%.17g", v);
    return b;
}

// Side file for large arrays; the JSON keeps only references into it.
struct Blob {
    std::vector<char> data;
    template <class T> std::string put(const T *p, size_t count, const char *dtype, const std::string &shape) {
        size_t off = data.size();
        const char *b = reinterpret_cast<const char *>(p);
        data.insert(data.end(), b, b + sizeof(T) * count);
        while (data.size() % 8) data.push_back(0);
        std::ostringstream s;
        s << "{\"@\": [" << off << ", " << count << ", \"" << dtype << "\"], \"shape\": [" << shape << "]}";
        return s.str();
    }
};

std::string matrix(const aiMatrix4x4 &m) {  // row-major, column vectors (translation in a4, b4, c4)
    std::ostringstream s;
    s << "[";
    const ai_real *v = &m.a1;
    for (int i = 0; i < 16; ++i) s << (i ? ", " : "") << num(v[i]);
    return s.str() + "]";
}

std::string metadata(const aiMetadata *md) {
    if (!md) return "{}";
    std::ostringstream s;
    s << "{";
    for (unsigned i = 0; i < md->mNumProperties; ++i) {
        const aiMetadataEntry &e = md->mValues[i];
        s << (i ? ", " : "") << esc(md->mKeys[i].C_Str()) << ": ";
        switch (e.mType) {
        case AI_BOOL: s << (*static_cast<bool *>(e.mData) ? "true" : "false"); break;
        case AI_INT32: s << *static_cast<int32_t *>(e.mData); break;
        case AI_UINT64: s << *static_cast<uint64_t *>(e.mData); break;
        case AI_FLOAT: s << num(*static_cast<float *>(e.mData)); break;
        case AI_DOUBLE: s << num(*static_cast<double *>(e.mData)); break;
        case AI_AISTRING: s << esc(static_cast<aiString *>(e.mData)->C_Str()); break;
        case AI_AIVECTOR3D: {
            const aiVector3D &v = *static_cast<aiVector3D *>(e.mData);
            s << "[" << num(v.x) << ", " << num(v.y) << ", " << num(v.z) << "]";
            break;
        }
        case AI_AIMETADATA: s << metadata(static_cast<aiMetadata *>(e.mData)); break;
        default: s << "null";
        }
    }
    return s.str() + "}";
}

void nodes(const aiNode *n, int parent, std::vector<std::string> &out) {
    int self = static_cast<int>(out.size());
    std::ostringstream s;
    s << "{\"name\": " << esc(n->mName.C_Str()) << ", \"parent\": " << parent
      << ", \"transform\": " << matrix(n->mTransformation) << ", \"meshes\": [";
    for (unsigned i = 0; i < n->mNumMeshes; ++i) s << (i ? ", " : "") << n->mMeshes[i];
    s << "], \"metadata\": " << metadata(n->mMetaData) << "}";
    out.push_back(s.str());
    for (unsigned i = 0; i < n->mNumChildren; ++i) nodes(n->mChildren[i], self, out);
}

std::string vec3s(Blob &blob, const aiVector3D *v, unsigned count) {
    std::vector<float> f(size_t(count) * 3);
    for (unsigned i = 0; i < count; ++i) {
        f[3 * i] = float(v[i].x);
        f[3 * i + 1] = float(v[i].y);
        f[3 * i + 2] = float(v[i].z);
    }
    return blob.put(f.data(), f.size(), "f4", std::to_string(count) + ", 3");
}

std::string mesh(Blob &blob, const aiMesh *m) {
    std::ostringstream s;
    s << "{\"name\": " << esc(m->mName.C_Str()) << ", \"num_vertices\": " << m->mNumVertices
      << ", \"primitive_types\": " << m->mPrimitiveTypes << ", \"material\": " << m->mMaterialIndex
      << ", \"morphing_method\": " << m->mMethod << ", \"vertices\": " << vec3s(blob, m->mVertices, m->mNumVertices);
    s << ", \"normals\": " << (m->mNormals ? vec3s(blob, m->mNormals, m->mNumVertices) : "null");
    unsigned uvs = 0;
    while (uvs < AI_MAX_NUMBER_OF_TEXTURECOORDS && m->mTextureCoords[uvs]) ++uvs;
    s << ", \"uv_channels\": " << uvs;
    if (uvs) s << ", \"uv0\": " << vec3s(blob, m->mTextureCoords[0], m->mNumVertices);
    std::vector<uint32_t> sizes, idx;
    for (unsigned f = 0; f < m->mNumFaces; ++f) {
        sizes.push_back(m->mFaces[f].mNumIndices);
        idx.insert(idx.end(), m->mFaces[f].mIndices, m->mFaces[f].mIndices + m->mFaces[f].mNumIndices);
    }
    s << ", \"face_sizes\": " << blob.put(sizes.data(), sizes.size(), "u4", std::to_string(sizes.size()))
      << ", \"face_indices\": " << blob.put(idx.data(), idx.size(), "u4", std::to_string(idx.size()));
    s << ", \"bones\": [";
    for (unsigned b = 0; b < m->mNumBones; ++b) {
        const aiBone *bone = m->mBones[b];
        std::vector<uint32_t> ids(bone->mNumWeights);
        std::vector<float> w(bone->mNumWeights);
        for (unsigned k = 0; k < bone->mNumWeights; ++k) {
            ids[k] = bone->mWeights[k].mVertexId;
            w[k] = float(bone->mWeights[k].mWeight);
        }
        s << (b ? ", " : "") << "{\"name\": " << esc(bone->mName.C_Str()) << ", \"offset\": " << matrix(bone->mOffsetMatrix)
          << ", \"vertex_ids\": " << blob.put(ids.data(), ids.size(), "u4", std::to_string(ids.size()))
          << ", \"weights\": " << blob.put(w.data(), w.size(), "f4", std::to_string(w.size())) << "}";
    }
    s << "], \"anim_meshes\": [";
    for (unsigned a = 0; a < m->mNumAnimMeshes; ++a) {
        const aiAnimMesh *am = m->mAnimMeshes[a];
        s << (a ? ", " : "") << "{\"name\": " << esc(am->mName.C_Str()) << ", \"weight\": " << num(am->mWeight)
          << ", \"num_vertices\": " << am->mNumVertices
          << ", \"vertices\": " << (am->mVertices ? vec3s(blob, am->mVertices, am->mNumVertices) : "null")
          << ", \"normals\": " << (am->mNormals ? vec3s(blob, am->mNormals, am->mNumVertices) : "null") << "}";
    }
    return s.str() + "]}";
}

std::string vector_keys(Blob &blob, const aiVectorKey *k, unsigned n) {
    std::vector<double> t(n), v(size_t(n) * 3);
    for (unsigned i = 0; i < n; ++i) {
        t[i] = k[i].mTime;
        v[3 * i] = k[i].mValue.x;
        v[3 * i + 1] = k[i].mValue.y;
        v[3 * i + 2] = k[i].mValue.z;
    }
    return "{\"times\": " + blob.put(t.data(), n, "f8", std::to_string(n)) +
           ", \"values\": " + blob.put(v.data(), v.size(), "f8", std::to_string(n) + ", 3") + "}";
}

std::string quat_keys(Blob &blob, const aiQuatKey *k, unsigned n) {
    std::vector<double> t(n), v(size_t(n) * 4);
    for (unsigned i = 0; i < n; ++i) {  // stored x, y, z, w (scipy's order)
        t[i] = k[i].mTime;
        v[4 * i] = k[i].mValue.x;
        v[4 * i + 1] = k[i].mValue.y;
        v[4 * i + 2] = k[i].mValue.z;
        v[4 * i + 3] = k[i].mValue.w;
    }
    return "{\"times\": " + blob.put(t.data(), n, "f8", std::to_string(n)) +
           ", \"values\": " + blob.put(v.data(), v.size(), "f8", std::to_string(n) + ", 4") + "}";
}

std::string animation(Blob &blob, const aiAnimation *a) {
    std::ostringstream s;
    s << "{\"name\": " << esc(a->mName.C_Str()) << ", \"duration\": " << num(a->mDuration)
      << ", \"ticks_per_second\": " << num(a->mTicksPerSecond) << ", \"channels\": [";
    for (unsigned c = 0; c < a->mNumChannels; ++c) {
        const aiNodeAnim *ch = a->mChannels[c];
        s << (c ? ", " : "") << "{\"node\": " << esc(ch->mNodeName.C_Str())
          << ", \"pre_state\": " << ch->mPreState << ", \"post_state\": " << ch->mPostState
          << ", \"position\": " << vector_keys(blob, ch->mPositionKeys, ch->mNumPositionKeys)
          << ", \"rotation\": " << quat_keys(blob, ch->mRotationKeys, ch->mNumRotationKeys)
          << ", \"scaling\": " << vector_keys(blob, ch->mScalingKeys, ch->mNumScalingKeys) << "}";
    }
    s << "], \"morph_channels\": [";
    for (unsigned c = 0; c < a->mNumMorphMeshChannels; ++c) {
        const aiMeshMorphAnim *ch = a->mMorphMeshChannels[c];
        s << (c ? ", " : "") << "{\"name\": " << esc(ch->mName.C_Str()) << ", \"keys\": [";
        for (unsigned k = 0; k < ch->mNumKeys; ++k) {
            const aiMeshMorphKey &key = ch->mKeys[k];
            s << (k ? ", " : "") << "{\"time\": " << num(key.mTime) << ", \"values\": [";
            for (unsigned i = 0; i < key.mNumValuesAndWeights; ++i) s << (i ? ", " : "") << key.mValues[i];
            s << "], \"weights\": [";
            for (unsigned i = 0; i < key.mNumValuesAndWeights; ++i) s << (i ? ", " : "") << num(key.mWeights[i]);
            s << "]}";
        }
        s << "]}";
    }
    s << "], \"mesh_channels\": [";
    for (unsigned c = 0; c < a->mNumMeshChannels; ++c) {
        const aiMeshAnim *ch = a->mMeshChannels[c];
        s << (c ? ", " : "") << "{\"name\": " << esc(ch->mName.C_Str()) << ", \"num_keys\": " << ch->mNumKeys << "}";
    }
    return s.str() + "]}";
}

}  // namespace

int main(int argc, char **argv) {
    if (argc < 3) {
        std::fprintf(stderr, "usage: %s INPUT OUT_PREFIX [--flags N] [--no-pivots]\n", argv[0]);
        return 64;
    }
    unsigned flags = aiProcess_Triangulate;
    bool pivots = true;
    for (int i = 3; i < argc; ++i) {
        if (std::strcmp(argv[i], "--flags") == 0 && i + 1 < argc) flags = unsigned(std::strtoul(argv[i + 1], nullptr, 0));
        if (std::strcmp(argv[i], "--no-pivots") == 0) pivots = false;
    }
    const std::string prefix = argv[2];

    Assimp::Importer importer;
    // engines built on assimp (e.g. Godot's former importer) turn this off: with it on, assimp 5.2
    // adds $AssimpFbx$ helper nodes for PreRotation but animates the joint with the full local TRS
    importer.SetPropertyBool(AI_CONFIG_IMPORT_FBX_PRESERVE_PIVOTS, pivots);
    const aiScene *scene = importer.ReadFile(argv[1], flags);
    std::ofstream json(prefix + ".json");
    if (!scene) {
        const std::string err = importer.GetErrorString();
        std::fprintf(stderr, "ASSIMP_ERROR: %s\n", err.c_str());
        json << "{\"error\": " << esc(err) << "}\n";
        return 2;
    }
    Blob blob;
    std::vector<std::string> node_list;
    nodes(scene->mRootNode, -1, node_list);
    json << "{\"assimp_version\": \"" << aiGetVersionMajor() << "." << aiGetVersionMinor() << "."
         << aiGetVersionPatch() << "\", \"flags\": " << flags << ", \"scene_flags\": " << scene->mFlags
         << ", \"metadata\": " << metadata(scene->mMetaData) << ",\n \"nodes\": [";
    for (size_t i = 0; i < node_list.size(); ++i) json << (i ? ",\n  " : "\n  ") << node_list[i];
    json << "],\n \"meshes\": [";
    for (unsigned i = 0; i < scene->mNumMeshes; ++i) json << (i ? ",\n  " : "\n  ") << mesh(blob, scene->mMeshes[i]);
    json << "],\n \"animations\": [";
    for (unsigned i = 0; i < scene->mNumAnimations; ++i)
        json << (i ? ",\n  " : "\n  ") << animation(blob, scene->mAnimations[i]);
    json << "]}\n";
    std::ofstream bin(prefix + ".bin", std::ios::binary);
    bin.write(blob.data.data(), std::streamsize(blob.data.size()));
    return json && bin ? 0 : 3;
}
